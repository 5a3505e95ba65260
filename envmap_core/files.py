"""Writing files atomically: the project's one writer.

Every file the toolkit writes (images, the ground-truth cache, reports, thresholds, benchmarks)
goes through :func:`write_atomic`: the content is written to a temporary file in the same folder
(keeping the suffix, since writers pick the format by it), then moved over the target with
:func:`os.replace`, so a reader never sees a half-written file and an error leaves nothing behind.
Concurrent writers of the same path (two Dask workers rendering the same reference) each write
their own temporary file; the last rename wins and either result is whole.

:func:`write_unless_current` skips the writing of files that already hold what a key names (the
report's images and charts on a rerun): the key and each file's size and modification time are kept
in a stamp beside the first file (``.<name>.key``); a file replaced, touched or removed since is
written again.
"""

from __future__ import annotations

import json
import os
import uuid
from typing import Callable, Sequence

__all__ = ["write_atomic", "write_text", "write_unless_current"]


def write_atomic(path, write: Callable[[str], None]) -> None:
    """Call ``write(temporary_path)``, then move the temporary file over ``path``.

    The temporary file is removed when ``write`` (or the rename) raises; the error propagates.
    """
    path = os.fspath(path)
    folder, name = os.path.split(os.path.abspath(path))
    temporary = os.path.join(folder, f".{name}.{uuid.uuid4().hex}{os.path.splitext(name)[1]}")
    try:
        write(temporary)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def write_text(path, text: str) -> None:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically."""
    def write(temporary):
        with open(temporary, "w", encoding="utf-8", newline="") as file:
            file.write(text)
    write_atomic(path, write)


def _stamp_path(path: str) -> str:
    folder, name = os.path.split(os.path.abspath(path))
    return os.path.join(folder, f".{name}.key")


def _file_state(path: str) -> list[int] | None:
    try:
        status = os.stat(path)
    except OSError:
        return None
    return [status.st_size, status.st_mtime_ns]


def write_unless_current(paths: Sequence, key: str, write: Callable[[], None]) -> bool:
    """Call ``write()``, which writes every file of ``paths``, unless they hold what ``key`` names.

    ``key`` names the files' content (a digest of everything that decides it, the caller's). The
    files are current when the stamp beside the first one (``.<name>.key``) holds ``key`` and the
    size and modification time each file had when it was written: a file another writer replaced,
    touched or removed since is not. Returns whether ``write`` ran. The stamp is written after
    ``write`` returns, atomically; an error leaves the previous stamp, which then no longer matches
    a file ``write`` replaced.
    """
    paths = [os.fspath(p) for p in paths]
    if not paths:
        raise ValueError("write_unless_current needs at least one path")
    stamp = _stamp_path(paths[0])
    try:
        with open(stamp, encoding="utf-8") as file:
            recorded = json.load(file)
    except (OSError, ValueError):
        recorded = None
    states = [_file_state(p) for p in paths]
    if (isinstance(recorded, dict) and recorded.get("key") == key and None not in states
            and recorded.get("files") == states):
        return False
    write()
    states = [_file_state(p) for p in paths]
    if None in states:
        missing = paths[states.index(None)]
        raise FileNotFoundError(f"{missing}: the writer did not write it")
    write_text(stamp, json.dumps({"key": key, "files": states}) + "\n")
    return True
