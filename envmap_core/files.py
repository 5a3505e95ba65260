"""Writing files atomically: the project's one writer.

Every file the toolkit writes (images, the ground-truth cache, reports, thresholds, benchmarks)
goes through :func:`write_atomic`: the content is written to a temporary file in the same folder
(keeping the suffix, since writers pick the format by it), then moved over the target with
:func:`os.replace`, so a reader never sees a half-written file and an error leaves nothing behind.
Concurrent writers of the same path (two Dask workers rendering the same reference) each write
their own temporary file; the last rename wins and either result is whole.
"""

from __future__ import annotations

import os
import uuid
from typing import Callable

__all__ = ["write_atomic", "write_text"]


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
