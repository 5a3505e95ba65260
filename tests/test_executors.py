"""Workers that die say why, and runs survive them: a real Dask LocalCluster of two spawned worker
processes whose tasks crash natively (a null-pointer read: SIGSEGV), exit, or are killed.

The independent things compared with are the operating system's own names and numbers
(:mod:`signal`), the process ids the crashing tasks write down themselves, and what they print.
"""

import ctypes
import logging
import os
import re
import signal
import sys

import pytest

from compare.engine.executors import DaskExecutor, TaskFailure, WorkerDeath

SIGSEGV = f"killed by SIGSEGV (signal {int(signal.SIGSEGV)})"


@pytest.fixture(scope="module")
def executor():
    with DaskExecutor(workers=2) as dask_executor:
        yield dask_executor


# ---------------------------------------------------------------------------- tasks (module level: workers import them)

def _read_null(name):
    """Print a line, then read address 0: a native crash (SIGSEGV) in the task's own thread."""
    print(f"{name}: reading address 0", file=sys.stderr, flush=True)
    ctypes.string_at(0)


def _crash_first_time(marker):
    """SIGSEGV the first time (the dying process's pid written to ``marker``), the pid after."""
    if not os.path.exists(marker):
        with open(marker, "w") as file:
            file.write(str(os.getpid()))
        ctypes.string_at(0)
    return os.getpid()


def _exit_then_sigkill(marker):
    """Exit with status 3 the first time (its pid in ``marker``), be killed by SIGKILL the second."""
    if not os.path.exists(marker):
        with open(marker, "w") as file:
            file.write(str(os.getpid()))
        os._exit(3)
    os.kill(os.getpid(), signal.SIGKILL)


def _crash_then_raise(marker):
    """SIGSEGV the first time (its pid in ``marker``), a ValueError on every later attempt."""
    if not os.path.exists(marker):
        with open(marker, "w") as file:
            file.write(str(os.getpid()))
        ctypes.string_at(0)
    raise ValueError("no good after the crash either")


def _square_loudly(k):
    print(f"square of {k}", file=sys.stderr, flush=True)
    return k * k


def _crash_in_a_dask_worker():
    """SIGSEGV in a Dask worker process, this process's pid anywhere else (as a crash that only
    two Dask workers side by side have shown)."""
    from distributed import get_worker
    try:
        get_worker()
    except ValueError:                   # not in a worker
        return os.getpid()
    ctypes.string_at(0)


def _deaths_logged(caplog):
    return [r.getMessage() for r in caplog.records
            if r.name == "compare.engine.executors" and r.levelno == logging.WARNING
            and "once more in a fresh process" not in r.getMessage()]


def _fresh_retries_logged(caplog):
    return [r.getMessage() for r in caplog.records
            if r.name == "compare.engine.executors" and "once more in a fresh process" in r.getMessage()]


# ---------------------------------------------------------------------------- tests

def test01_a_task_that_segfaults_twice_fails_naming_the_signal_where_and_what_it_printed(executor, caplog):
    """Compared with: SIGSEGV's number from the OS's signal table, the task's own stderr line and
    its function's name. Fails if the nanny's exit status is lost (the old message only said
    'all those workers died'), if a retry is not charged to its own attempt, or if the message
    spans lines."""
    out = dict(executor.map(_read_null, [("case-a",)], labels=["flat/crashy"]))
    failure = out[0]
    assert isinstance(failure, TaskFailure) and failure.attempts == 3
    message = failure.message
    assert "\n" not in message, message
    assert message.startswith("KilledWorker: the worker process died on both attempts: 1) pid "), message
    assert message.count(SIGSEGV) == 3, message          # two workers, then a fresh process of its own
    assert re.search(rf"; 3\) in a fresh process: pid \d+ {re.escape(SIGSEGV)}$", message), message
    pids = re.findall(r"\d\) (?:in a fresh process: )?pid (\d+) ", message)
    assert len(set(pids)) == 3, message                   # each retry ran in another process
    assert message.count(f"at string_at (__init__.py:") == 2 and "from _read_null (test_executors.py:" in message
    assert message.count("stderr: case-a: reading address 0") == 2, message
    assert re.search(r"rss \d+ MiB \(peak \d+ MiB\)", message), message
    logged = _deaths_logged(caplog)
    assert len(logged) == 2 and all("flat/crashy" in m and SIGSEGV in m for m in logged), logged


def test02_a_task_that_crashes_only_on_its_first_attempt_succeeds_in_a_fresh_process(executor, tmp_path, caplog):
    """Compared with: the pid the first attempt wrote before it crashed. Fails if a native crash
    is not retried, or if the retry were run in the process that died."""
    marker = tmp_path / "crashed"
    out = dict(executor.map(_crash_first_time, [(str(marker),)], labels=["flat/once"]))
    first_pid = int(marker.read_text())
    assert not isinstance(out[0], TaskFailure), out[0]
    assert out[0] != first_pid
    logged = _deaths_logged(caplog)
    assert len(logged) == 1 and f"flat/once: pid {first_pid} {SIGSEGV}" in logged[0], logged


def test03_when_both_attempts_die_differently_the_message_names_each_cause_in_order(executor, tmp_path):
    """Compared with: the exit status and signal the task chose (3, then SIGKILL = 9) and the pid
    of the first attempt. Fails if only the last worker's death is reported."""
    marker = tmp_path / "exited"
    out = dict(executor.map(_exit_then_sigkill, [(str(marker),)]))
    message = out[0].message
    first_pid = int(marker.read_text())
    assert f"1) pid {first_pid} exited with code 3" in message, message
    assert re.search(rf"; 2\) pid \d+ killed by SIGKILL \(signal {int(signal.SIGKILL)}[;)]", message), message
    assert "\n" not in message


def test04_healthy_tasks_beside_a_crashing_one_keep_their_results_and_their_stderr(executor, capfd):
    """Compared with: k * k, and the lines the tasks print. Fails if a worker's death is charged
    to the task queued behind the one that killed it, or if a worker's stderr no longer reaches
    this process's stderr (it goes through the black box's file now)."""
    arguments = [(k,) for k in range(5)]
    out = dict(executor.map(_square_loudly, arguments))
    assert out == {k: k * k for k in range(5)}
    err = capfd.readouterr().err
    assert all(f"square of {k}\n" in err for k in range(5)), err
    mixed = dict(executor.map(_square_or_crash, [(k,) for k in range(6)]))
    assert {k: v for k, v in mixed.items() if k != 2} == {k: k * k for k in range(6) if k != 2}
    assert isinstance(mixed[2], TaskFailure) and mixed[2].message.count(SIGSEGV) == 3


def test05_a_task_that_raises_after_its_worker_died_says_both(executor, tmp_path):
    """Compared with: the exception the task raised and the pid of its first, crashed attempt.
    Fails if the raised error hides that the first attempt's worker died (or why)."""
    marker = tmp_path / "crashed"
    out = dict(executor.map(_crash_then_raise, [(str(marker),)]))
    message = out[0].message
    assert message.startswith("ValueError: no good after the crash either (at test_executors.py:"), message
    assert f"; before that its worker process died: pid {int(marker.read_text())} {SIGSEGV}" in message, message
    assert "\n" not in message


def _square_or_crash(k):
    if k == 2:
        ctypes.string_at(0)
    return k * k


def test06_causes_read_as_the_kernel_and_dask_would_say_them():
    """Compared with: the signal table and what each cause implies. Fails if a SIGKILL is blamed on
    the OOM killer when /proc/vmstat says it did not run, or a SIGTERM at the memory limit is not
    told apart from one at rest."""
    kill = -int(signal.SIGKILL)
    assert WorkerDeath(1, kill, oom_kills=1).cause() == "killed by SIGKILL (signal 9; the kernel's OOM killer)"
    assert WorkerDeath(1, kill, oom_kills=0).cause() == "killed by SIGKILL (signal 9; not the kernel's OOM killer)"
    assert WorkerDeath(1, kill).cause() == "killed by SIGKILL (signal 9; likely the OOM killer)"
    term = -int(signal.SIGTERM)
    assert WorkerDeath(1, term, peak_rss=2**30, memory_limit=2**30).cause() == \
        "killed by SIGTERM (signal 15; the worker memory limit is 1.0 GiB)"
    assert WorkerDeath(1, term, peak_rss=2**20, memory_limit=2**30).cause() == "killed by SIGTERM (signal 15)"
    assert WorkerDeath(7, 1).describe() == "pid 7 exited with code 1"


def test07_a_task_killed_by_a_signal_in_both_workers_succeeds_in_a_fresh_process(executor, caplog):
    """A task that crashes (SIGSEGV) in every Dask worker and runs anywhere else: its result comes
    from a fresh process spawned outside Dask (its pid, neither this process's nor a worker's), and
    the retry is logged with both deaths. Fails when a native crash on both attempts is called
    failed without that third attempt, or when the third attempt runs in a Dask worker again."""
    workers = set(executor.client.run(os.getpid).values())
    out = dict(executor.map(_crash_in_a_dask_worker, [()], labels=["glass/crashy"]))
    assert isinstance(out[0], int), out[0]
    assert out[0] != os.getpid() and out[0] not in workers, (out[0], workers)
    retries = _fresh_retries_logged(caplog)
    assert len(retries) == 1 and retries[0].startswith("glass/crashy: KilledWorker: the worker process died on "
                                                      "both attempts") and retries[0].count(SIGSEGV) == 2, retries


def _environment(names):
    return {name: os.environ.get(name) for name in names}


def test08_the_workers_do_not_get_the_malloc_trim_threshold_dask_sets(executor):
    """Dask's nanny sets MALLOC_TRIM_THRESHOLD_ in every worker (its pre-spawn-environ), under which
    Mitsuba's LLVM kernels crash on the glass scenes (compare.engine.executors.UNSET_WORKER_ENVIRONMENT);
    the workers started here do not have it, and keep Dask's other settings (OMP_NUM_THREADS=1). Fails
    when the override does not reach the nanny, or replaces Dask's whole environment."""
    assert "MALLOC_TRIM_THRESHOLD_" not in os.environ
    seen = dict(executor.map(_environment, [(("MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS"),)] * 2))
    assert all(env == {"MALLOC_TRIM_THRESHOLD_": None, "OMP_NUM_THREADS": "1"} for env in seen.values()), seen
