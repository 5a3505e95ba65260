"""Where cases run: in this process (:class:`SerialExecutor`) or on a Dask cluster (:class:`DaskExecutor`).

The executor is chosen at the edge (the command line: ``--workers N``, ``--scheduler ADDRESS``),
never inside a task. A task is a module-level function and picklable arguments returning plain
data (numpy arrays and small dicts); :meth:`Executor.map` yields ``(index, result)`` as tasks
finish, where a task that raised twice (or whose worker died twice) yields a :class:`TaskFailure`
with a one-line message instead of stopping the run.

Workers of a :class:`DaskExecutor` started here are processes (spawn start method) with one thread
each; every task caps drjit's thread pool to the worker's share of its machine's cores (the
cores divided by the workers on that host) and, for an ``exclusive`` map, which runs one task at a
time on the whole cluster, to all of them. Each task activates its own Mitsuba variant (the
ground-truth entry points call :func:`compare.truth.variants.use_variant`).

A worker process of a cluster started here that dies while running a task says why: its nanny
(which lives in this process) reports the exit status (``killed by SIGSEGV (signal 11)``,
``exited with code 1``), and the worker's black box adds its memory (sampled every 0.25 s while a
task runs), the innermost frames that Python's fault handler found and the task's last stderr
lines (a worker's stderr goes to a file in a temporary folder, relayed to this process's stderr
line by line). Each death is logged (this module's ``logging`` logger, a warning) and, once the
task has died on both attempts, is part of its :class:`TaskFailure` message; the retry runs in
another worker process (the dead one is gone). A task whose worker was killed by a signal on both
attempts (a native crash) runs once more in a fresh process of its own, spawned here outside Dask
(:func:`_in_fresh_process`), before it is called failed: Mitsuba's LLVM kernels have been seen to
crash (SIGSEGV in a kernel that calls Embree) on the glass scenes' renders where glibc's malloc trim
threshold is set, which Dask's nanny sets in every worker: the workers started here do not get it
(:data:`UNSET_WORKER_ENVIRONMENT`), and the retry is what is left for a worker of another cluster.
At most one task per worker thread is in flight,
so a worker that dies takes only its own task with it, not the one queued behind it.
"""

from __future__ import annotations

import faulthandler
import functools
import itertools
import json
import logging
import multiprocessing
import os
import re
import resource
import shutil
import signal
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Iterator, Sequence

import dask
import drjit as dr
from distributed import Client, KilledWorker, LocalCluster, Nanny, as_completed, get_worker

from envmap_core.backend import BackendUnavailable

from compare.errors import InputError

__all__ = ["TaskFailure", "WorkerDeath", "Executor", "SerialExecutor", "DaskExecutor", "make_executor",
           "UNSET_WORKER_ENVIRONMENT", "one_line"]

log = logging.getLogger(__name__)

#: Errors that no retry can mend: they stop the run (one line, exit 2), not one case.
FATAL = (BackendUnavailable, InputError)


@dataclass(frozen=True)
class TaskFailure:
    """A task that failed ``attempts`` times; ``message`` is one line."""
    message: str
    attempts: int = 2


def one_line(error: BaseException) -> str:
    """``Type: message`` on one line, with where it was raised (file:line of the innermost frame)."""
    text = " ".join(str(error).split()) or type(error).__name__
    frames = traceback.extract_tb(error.__traceback__)
    where = f" (at {os.path.basename(frames[-1].filename)}:{frames[-1].lineno})" if frames else ""
    return f"{type(error).__name__}: {text}{where}"


class Executor:
    """The interface: ``parallel``, ``map``, ``describe``, ``close`` (and use as a context manager)."""
    parallel = False

    def map(self, function: Callable, arguments: Sequence[tuple], *, labels: Sequence[str] = (),
            exclusive: bool = False) -> Iterator[tuple[int, Any]]:
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        raise NotImplementedError

    def peak_memory(self) -> dict[str, int]:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SerialExecutor(Executor):
    """Every task in this process, one after the other, in order (``exclusive`` changes nothing)."""
    parallel = False

    def map(self, function, arguments, *, labels=(), exclusive=False):
        for index, args in enumerate(arguments):
            yield index, _attempt(function, args)

    def peak_memory(self) -> dict[str, int]:
        """This process's peak resident memory, bytes."""
        return {"serial": _peak_rss()}

    def describe(self):
        return {"kind": "serial", "workers": 1, "threads": os.cpu_count()}


def _attempt(function, args, attempts: int = 2):
    """``function(*args)``, run again once when it raises; a TaskFailure after the last attempt."""
    for attempt in range(1, attempts + 1):
        try:
            return function(*args)
        except FATAL:
            raise
        except Exception as error:       # a broken case is reported with the others, not fatal
            if attempt == attempts:
                return TaskFailure(one_line(error), attempts)


# ---------------------------------------------------------------------------- Dask

def _on_worker(function, args, shares: dict[str, int], exclusive: bool, black_box: str | None):
    """Run a task on a Dask worker: cap drjit's threads, then call ``function(*args)``, recorded in
    the process's :class:`_BlackBox` in the folder ``black_box`` (None: a cluster not started here)."""
    cores = os.cpu_count() or 1
    worker = get_worker()
    host = worker.address.rsplit(":", 1)[0]
    _cap_threads(cores if exclusive else max(1, cores // max(1, shares.get(host, 1))))
    box = _BlackBox.of_this_process(black_box) if black_box is not None else None
    if box is None:
        return function(*args)
    box.begin(worker.get_current_task())
    try:
        return function(*args)
    finally:
        box.end()


def _cap_threads(threads: int) -> None:
    """drjit's thread pool at ``threads`` (a task's share of its machine's cores)."""
    if dr.thread_count() != threads:
        dr.set_thread_count(threads)


def _memory() -> tuple[int | None, int | None]:
    """This process's resident set size and its peak so far, bytes (VmRSS, VmHWM; None without /proc)."""
    values: dict[str, int] = {}
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    values[line[:5]] = int(line.split()[1]) * 1024
    except OSError:
        pass
    return values.get("VmRSS"), values.get("VmHWM")


def _peak_rss() -> int:
    """This process's peak resident set size in bytes (VmHWM; ru_maxrss where /proc is missing)."""
    peak = _memory()[1]
    return peak if peak is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


# ---------------------------------------------------------------------------- worker deaths

#: How often a worker's black box samples its memory while a task runs, seconds.
SAMPLE_PERIOD = 0.25


class _BlackBox:
    """What a worker process leaves behind for its nanny when it dies, in ``folder``:

    * ``<pid>.err``: its stderr (file descriptor 2);
    * ``<pid>.fault``: the stack of every thread, written by Python's fault handler on SIGSEGV,
      SIGFPE, SIGABRT, SIGBUS and SIGILL;
    * ``<pid>.json``: while a task runs, its key, the size of ``<pid>.err`` when it began and the
      process's memory (``rss``, ``peak_rss``, bytes), rewritten every :data:`SAMPLE_PERIOD` s.
    """
    _this_process: "_BlackBox | None" = None

    @classmethod
    def of_this_process(cls, folder: str) -> "_BlackBox | None":
        """This process's black box in ``folder`` (None where it cannot write there)."""
        if cls._this_process is None or cls._this_process.folder != folder:
            try:
                cls._this_process = cls(folder)
            except OSError:
                return None
        return cls._this_process

    def __init__(self, folder: str):
        self.folder = folder
        pid = os.getpid()
        self.path = os.path.join(folder, f"{pid}.json")
        # stderr into <pid>.err (the executor relays it), the fault handler's stacks into <pid>.fault
        sys.stderr.flush()
        err = os.open(os.path.join(folder, f"{pid}.err"), os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(err, 2)
        os.close(err)
        self.fault = open(os.path.join(folder, f"{pid}.fault"), "w", encoding="utf-8")
        faulthandler.enable(file=self.fault, all_threads=True)
        self.lock = threading.Lock()
        self.state: dict[str, Any] = {"pid": pid, "task": None, "stderr_from": 0}
        threading.Thread(target=self._sample, name="black-box", daemon=True).start()

    def begin(self, task) -> None:
        sys.stderr.flush()
        with self.lock:
            self.state.update(task=str(task), stderr_from=os.fstat(2).st_size)
        self._write()

    def end(self) -> None:
        sys.stderr.flush()
        with self.lock:
            self.state["task"] = None
        self._write()

    def _sample(self) -> None:
        while True:
            time.sleep(SAMPLE_PERIOD)
            if self.state["task"] is not None:
                self._write()

    def _write(self) -> None:
        with self.lock:
            rss, peak = _memory()
            self.state.update(rss=rss, peak_rss=peak)
            try:
                with open(self.path + ".tmp", "w", encoding="utf-8") as file:
                    json.dump(self.state, file)
                os.replace(self.path + ".tmp", self.path)
            except OSError:              # the folder is gone (the executor closed): nothing to tell
                pass


@dataclass(frozen=True)
class WorkerDeath:
    """A worker process that died while running a task.

    ``exitcode`` is multiprocessing's (``-N``: killed by signal N, else its exit status); ``rss``
    (resident memory) and ``peak_rss`` (the process's peak so far) are in bytes, from the last
    sample before it died (None: no sample);
    ``fatal`` is Python's fault handler's verdict with the task thread's innermost frames (``""``:
    none, as for SIGKILL or an exit); ``stderr`` the task's last stderr lines on one line;
    ``memory_limit`` the worker's Dask memory limit in bytes (0: none); ``oom_kills`` how many
    processes the kernel's OOM killer ended on this machine meanwhile (None: unknown).
    """
    pid: int
    exitcode: int
    rss: int | None = None
    peak_rss: int | None = None
    fatal: str = ""
    stderr: str = ""
    memory_limit: int = 0
    oom_kills: int | None = None

    def cause(self) -> str:
        """``killed by SIGSEGV (signal 11)``, ``exited with code 1``, with what the kill most likely was."""
        if self.exitcode >= 0:
            return f"exited with code {self.exitcode}"
        number = -self.exitcode
        try:
            name = signal.Signals(number).name
        except ValueError:
            name = "an unknown signal"
        why = ""
        if number == signal.SIGKILL:
            why = {None: "; likely the OOM killer", 0: "; not the kernel's OOM killer"}.get(
                self.oom_kills, "; the kernel's OOM killer")
        elif number == signal.SIGTERM and self.memory_limit and (self.peak_rss or 0) >= 0.8 * self.memory_limit:
            why = f"; the worker memory limit is {_size(self.memory_limit)}"
        return f"killed by {name} (signal {number}{why})"

    def describe(self) -> str:
        """One line: ``pid 4242 killed by SIGSEGV (signal 11), Fatal Python error: ..., rss 180 MiB
        (peak 190 MiB), stderr: ...``."""
        parts = [f"pid {self.pid} {self.cause()}"]
        if self.fatal:
            parts.append(self.fatal)
        if self.rss is not None:
            parts.append(f"rss {_size(self.rss)} (peak {_size(self.peak_rss or self.rss)})")
        if self.stderr:
            parts.append(f"stderr: {self.stderr}")
        return ", ".join(parts)


def _size(count: int) -> str:
    """Bytes as ``512 MiB`` or ``1.5 GiB``."""
    return f"{count / 2**20:.0f} MiB" if count < 2**30 else f"{count / 2**30:.1f} GiB"


def _trim(text: str, limit: int = 200) -> str:
    """``text`` on one line, at most ``limit`` characters (an ellipsis where cut)."""
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit - 1] + "\u2026"


_FATAL = re.compile(r"^Fatal Python error: (.*)$", re.MULTILINE)
_THREAD = re.compile(r"^(?=(?:Current thread|Thread) 0x)", re.MULTILINE)
_FRAME = re.compile(r'^\s+File "([^"]+)", line (\d+) in (\S+)', re.MULTILINE)


def _fault_verdict(dump: str) -> str:
    """Python's fault handler's verdict in ``dump`` (what it wrote when the process crashed) with
    the two innermost frames of the task's thread (the one running :func:`_on_worker`, else the
    current one), one line: ``Fatal Python error: Segmentation fault at f (a.py:3) from g (b.py:9)``;
    ``""`` for no verdict."""
    verdicts = list(_FATAL.finditer(dump))
    if not verdicts:
        return ""
    dump = dump[verdicts[-1].start():]
    verdict = f"Fatal Python error: {verdicts[-1].group(1).strip()}"
    blocks = _THREAD.split(dump)[1:]
    task = [_FRAME.findall(b) for b in blocks if f" in {_on_worker.__name__}\n" in b]
    current = [_FRAME.findall(b) for b in blocks if b.startswith("Current thread")]
    frames = (task or current or [[]])[0][:2]
    if frames:
        verdict += " at " + " from ".join(f"{name} ({os.path.basename(path)}:{line})" for path, line, name in frames)
    return _trim(verdict)


def _last_lines(text: str, count: int = 3) -> str:
    """The last ``count`` non-blank lines of ``text``, joined by `` | `` on one trimmed line."""
    return _trim(" | ".join([line for line in text.splitlines() if line.strip()][-count:]))


def _oom_kills() -> int | None:
    """How many processes the kernel's OOM killer has ended since boot (``oom_kill`` in /proc/vmstat)."""
    try:
        with open("/proc/vmstat", encoding="ascii") as vmstat:
            for line in vmstat:
                if line.startswith("oom_kill "):
                    return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return None


class _WatchedNanny(Nanny):
    """A Nanny that tells ``on_exit(pid, exitcode, memory_limit)`` how each of its worker processes
    ended (``exitcode`` as multiprocessing gives it), before it starts the next one."""

    def __init__(self, *args, on_exit: Callable[[int, int, int], None], **kwargs):
        super().__init__(*args, **kwargs)
        self._report_exit = on_exit
        self._worker_pid: int | None = None

    async def instantiate(self):
        status = await super().instantiate()
        self._worker_pid = self.pid
        return status

    def _on_worker_exit_sync(self, exitcode):
        # distributed calls this once the worker process has ended; the restart comes after
        pid, self._worker_pid = self._worker_pid, None
        if pid is not None:
            try:
                self._report_exit(pid, exitcode, self.memory_manager.memory_limit or 0)
            except Exception:
                log.exception("could not read why worker process %d ended", pid)
        return super()._on_worker_exit_sync(exitcode)


class _DeathWatch:
    """For a cluster started here: the workers' black-box folder, the relay of their stderr to
    this process's stderr, and the deaths their nannies report (:class:`WorkerDeath` by task key)."""

    def __init__(self):
        self.folder = tempfile.mkdtemp(prefix="envmap-workers-")
        self.labels: dict[str, str] = {}
        self.deaths: dict[str, list[WorkerDeath]] = {}
        self.changed = threading.Condition()
        self._oom_kills = _oom_kills()
        self._relayed: dict[str, int] = {}
        self._relay_lock = threading.Lock()
        self._stop = threading.Event()
        self._relay_thread = threading.Thread(target=self._relay_loop, name="worker-stderr", daemon=True)
        self._relay_thread.start()

    def on_exit(self, pid: int, exitcode: int, memory_limit: int) -> None:
        """A worker process ended (called on the cluster's event loop, so it only reads files and
        logs): a death if it was running a task."""
        try:
            with open(os.path.join(self.folder, f"{pid}.json"), encoding="utf-8") as file:
                state = json.load(file)
        except (OSError, ValueError):
            state = {}
        if state.get("task") is None:
            log.debug("worker process %d ended (exitcode %d) between tasks", pid, exitcode)
            return
        fatal = stderr = ""
        try:
            with open(os.path.join(self.folder, f"{pid}.err"), "rb") as file:
                file.seek(state.get("stderr_from", 0))
                stderr = _last_lines(file.read().decode(errors="replace"))
            with open(os.path.join(self.folder, f"{pid}.fault"), encoding="utf-8", errors="replace") as file:
                fatal = _fault_verdict(file.read())
        except OSError:
            pass
        oom_kills = None
        if exitcode == -signal.SIGKILL:
            now = _oom_kills()
            if now is not None and self._oom_kills is not None:
                oom_kills = now - self._oom_kills
            self._oom_kills = now
        death = WorkerDeath(pid, exitcode, state.get("rss"), state.get("peak_rss"), fatal, stderr,
                            memory_limit, oom_kills)
        task = state["task"]
        with self.changed:
            self.deaths.setdefault(task, []).append(death)
            self.changed.notify_all()
        log.warning("worker process died running %s: %s", self.labels.get(task, task), death.describe())

    def wait(self, task: str, count: int, timeout: float = 10.0) -> list[WorkerDeath]:
        """The deaths recorded for ``task``, once there are ``count`` (or ``timeout`` s passed: the
        scheduler may hear of a death before the nanny does)."""
        with self.changed:
            self.changed.wait_for(lambda: len(self.deaths.get(task, ())) >= count, timeout)
            return list(self.deaths.get(task, ()))

    def forget(self, task: str) -> list[WorkerDeath]:
        """Drop what is kept about ``task``; its deaths so far."""
        self.labels.pop(task, None)
        with self.changed:
            return self.deaths.pop(task, [])

    def relay(self, *, final: bool = False) -> None:
        """Copy what the workers wrote to stderr since the last call to this process's stderr (whole
        lines; everything when ``final``)."""
        with self._relay_lock:
            try:
                entries = [e for e in os.scandir(self.folder) if e.name.endswith(".err")]
            except OSError:
                return
            for entry in entries:
                done = self._relayed.get(entry.name, 0)
                try:
                    if entry.stat().st_size <= done:
                        continue
                    with open(entry.path, "rb") as file:
                        file.seek(done)
                        chunk = file.read()
                except OSError:
                    continue
                if not final:
                    chunk = chunk[:chunk.rfind(b"\n") + 1]
                if not chunk:
                    continue
                self._relayed[entry.name] = done + len(chunk)
                try:
                    sys.stderr.write(chunk.decode(errors="replace"))
                    sys.stderr.flush()
                except (OSError, ValueError, AttributeError):     # no stderr left to write to
                    pass

    def _relay_loop(self) -> None:
        while not self._stop.wait(SAMPLE_PERIOD):
            self.relay()

    def close(self) -> None:
        self._stop.set()
        self._relay_thread.join()
        self.relay(final=True)
        shutil.rmtree(self.folder, ignore_errors=True)


def _death_message(error: KilledWorker, deaths: Sequence[WorkerDeath]) -> str:
    """One line for a task whose workers died ``allowed_failures + 1`` times, with each death's cause."""
    count = error.allowed_failures + 1
    if not deaths:
        worker = error.last_worker
        return (f"KilledWorker: {count} worker processes died holding this task (the last: pid {worker.pid} at "
                f"{worker.address}); why is in their own logs")
    lead = "on both attempts" if len(deaths) == count == 2 else f"{len(deaths)} of {count} times while running it"
    return f"KilledWorker: the worker process died {lead}: " + "; ".join(
        f"{attempt}) {death.describe()}" for attempt, death in enumerate(deaths, 1))


def _fresh_main(connection, function, args, threads: int) -> None:
    """The body of :func:`_in_fresh_process`'s child: cap drjit's threads, run the task, send back
    ``(True, result)`` or ``(False, its one-line error)``."""
    faulthandler.enable(all_threads=True)
    _cap_threads(threads)
    try:
        outcome = (True, function(*args))
    except BaseException as error:        # the task's own error, for the parent to report
        outcome = (False, one_line(error))
    connection.send(outcome)
    connection.close()


def _in_fresh_process(function, args, threads: int):
    """Run ``function(*args)`` once in a fresh process of its own (spawned, not a Dask worker) and
    return its result; :class:`TaskFailure` (attempt 3) when it raises or the process dies, naming
    the exit status (``killed by SIGSEGV (signal 11)``)."""
    context = multiprocessing.get_context("spawn")
    receive, send = context.Pipe(duplex=False)
    process = context.Process(target=_fresh_main, args=(send, function, args, threads), daemon=True)
    process.start()
    send.close()
    try:
        ok, value = receive.recv()
    except EOFError:                      # it died before it could answer
        process.join()
        return TaskFailure(f"in a fresh process: pid {process.pid} {WorkerDeath(process.pid, process.exitcode).cause()}", 3)
    finally:
        receive.close()
    process.join()
    return value if ok else TaskFailure(f"in a fresh process: {value}", 3)


#: what Dask's nanny sets in a worker's environment that this project's workers do not get: with glibc's
#: malloc trim threshold set (Dask's default 65536), a freed large block is unmapped at once, and
#: Mitsuba's LLVM kernels then crash (SIGSEGV in a kernel that calls Embree) on the glass scenes'
#: deterministic renders, in a plain process too: glass_slab's 96 px, 16 x 16 render with jitter seed 1
#: crashed in 2 of 3 runs alone and 10 of 12 beside another (seed 2: 0 of 12); without the variable, 0 of
#: 19 renders crashed. So it is a read of freed memory inside Mitsuba or drjit,
#: which glibc's default (the freed block stays mapped) hides; whose memory it is was not found.
UNSET_WORKER_ENVIRONMENT = ("MALLOC_TRIM_THRESHOLD_",)


def _worker_environment() -> dict:
    """Dask's ``distributed.nanny.pre-spawn-environ`` less :data:`UNSET_WORKER_ENVIRONMENT`."""
    environ = dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {}
    return {k: v for k, v in environ.items() if k not in UNSET_WORKER_ENVIRONMENT}


class DaskExecutor(Executor):
    """Tasks on a ``dask.distributed`` cluster: a LocalCluster of ``workers`` processes, or the
    scheduler at ``scheduler`` (``tcp://host:port``, started with ``dask scheduler`` / ``dask worker``).

    A task that raises is retried once (``retries=1``); a worker that dies mid-task is replaced
    and the task rescheduled once, in another worker process (``distributed.scheduler.allowed-failures
    = 1`` for a cluster started here; an existing scheduler keeps its own setting). The workers of a
    cluster started here say why they died (:class:`WorkerDeath`, logged and in the task's
    :class:`TaskFailure`); those of an existing scheduler only that they did.
    """
    parallel = True

    def __init__(self, *, workers: int | None = None, scheduler: str | None = None, timeout: float = 30.0):
        if (workers is None) == (scheduler is None):
            raise ValueError("give either workers or scheduler")
        self.cluster = None
        self._watch: _DeathWatch | None = None
        try:
            if scheduler is None:
                if workers < 1:
                    raise InputError(f"--workers must be >= 1, got {workers}")
                dask.config.set({"distributed.worker.multiprocessing-method": "spawn",
                                 "distributed.scheduler.allowed-failures": 1,
                                 "distributed.worker.daemon": False,
                                 "distributed.nanny.pre-spawn-environ": _worker_environment()})
                self._watch = _DeathWatch()
                self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                            dashboard_address=None, silence_logs=40,
                                            # its HTTP server on a free loopback port (8787 may be taken)
                                            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                                            worker_class=functools.partial(_WatchedNanny,
                                                                           on_exit=self._watch.on_exit))
                self.client = Client(self.cluster, timeout=timeout)
            else:
                self.client = Client(scheduler, timeout=timeout)
                self.client.wait_for_workers(1, timeout=timeout)
        except OSError as error:
            self.close()
            raise InputError(f"--scheduler {scheduler}: cannot connect ({one_line(error)})") from None
        except TimeoutError:
            self.close()
            raise InputError(f"--scheduler {scheduler}: no worker joined within {timeout:g} s") from None
        self.address = self.client.scheduler.address

    def _shares(self) -> dict[str, int]:
        """Workers per host."""
        shares: dict[str, int] = {}
        for address in self.client.scheduler_info()["workers"]:
            host = address.rsplit(":", 1)[0]
            shares[host] = shares.get(host, 0) + 1
        return shares

    def _threads(self) -> int:
        """Worker threads in the cluster now."""
        return sum(self.client.nthreads().values())

    def map(self, function, arguments, *, labels=(), exclusive=False):
        shares = self._shares()
        black_box = self._watch and self._watch.folder

        def submit(index):
            future = self.client.submit(_on_worker, function, arguments[index], shares, exclusive, black_box,
                                        pure=False, retries=1)
            if self._watch is not None:
                self._watch.labels[str(future.key)] = labels[index] if index < len(labels) else f"task {index}"
            return future

        cores = os.cpu_count() or 1
        fresh_threads = cores if exclusive else max(1, cores // max(1, sum(shares.values())))

        def fresh(index):                # how a task killed twice by a signal runs once more
            return function, arguments[index], fresh_threads

        if exclusive:                    # one task at a time on the whole cluster
            for index in range(len(arguments)):
                yield index, self._outcome(submit(index), fresh(index))
            return
        # at most one task per worker thread in flight: the scheduler charges a worker's death to
        # every task it holds, the one queued behind the task that killed it included
        waiting = iter(range(len(arguments)))
        futures: dict[Any, int] = {}
        finished = as_completed(loop=self.client.loop)

        def top_up():
            for index in itertools.islice(waiting, max(0, max(1, self._threads()) - len(futures))):
                future = submit(index)
                futures[future] = index
                finished.add(future)

        top_up()
        for future in finished:
            index = futures.pop(future)
            top_up()
            yield index, self._outcome(future, fresh(index))

    def _outcome(self, future, fresh=None):
        """The task's result or its :class:`TaskFailure`; ``fresh`` = (function, args, threads): where
        both attempts' workers were killed by a signal, the task runs once more in a fresh process."""
        task = str(future.key)
        if self._watch is not None:      # what the workers wrote to stderr before the task ended
            self._watch.relay()
        try:
            return future.result()
        except FATAL:
            raise
        except KilledWorker as error:    # its worker died twice
            deaths = self._watch.wait(task, error.allowed_failures + 1) if self._watch else []
            message = _death_message(error, deaths)
            if not (deaths and all(d.exitcode < 0 for d in deaths) and fresh is not None):
                return TaskFailure(message, error.allowed_failures + 1)
            # killed by a signal each time (a native crash): once more in a fresh process of its own
            log.warning("%s: %s; once more in a fresh process", self._watch.labels.get(task, task), message)
            outcome = _in_fresh_process(*fresh)
            if isinstance(outcome, TaskFailure):
                return TaskFailure(f"{message}; 3) {outcome.message}", error.allowed_failures + 2)
            return outcome
        except Exception as error:       # the task raised twice (perhaps after its worker died)
            message = one_line(error)
            earlier = self._watch.deaths.get(task, []) if self._watch else []
            if earlier:
                message += "; before that its worker process died: " + "; ".join(d.describe() for d in earlier)
            return TaskFailure(message, 2)
        finally:
            future.release()
            if self._watch is not None:
                self._watch.forget(task)

    def peak_memory(self) -> dict[str, int]:
        """Each worker process's peak resident memory so far, bytes (Linux VmHWM)."""
        return self.client.run(_peak_rss)

    def describe(self):
        info = self.client.scheduler_info()["workers"]
        return {"kind": "dask", "scheduler": self.address, "local": self.cluster is not None,
                "workers": len(info), "hosts": len(self._shares()),
                "threads_per_worker": sorted({w.get("nthreads", 1) for w in info.values()})}

    def close(self):
        client = getattr(self, "client", None)
        if client is not None:
            client.close()
        if self.cluster is not None:
            self.cluster.close()
            self.cluster = None
        if self._watch is not None:
            self._watch.close()
            self._watch = None


def make_executor(*, workers: int | None = None, scheduler: str | None = None) -> Executor:
    """Serial without arguments; a :class:`DaskExecutor` for ``workers`` or ``scheduler``."""
    if workers is not None and scheduler is not None:
        raise InputError("give --workers or --scheduler, not both")
    if workers is None and scheduler is None:
        return SerialExecutor()
    return DaskExecutor(workers=workers, scheduler=scheduler)
