"""The drjit array backend the cube-map renderer runs on.

All array code of ``envmap_core`` goes through :func:`backend`, which returns the
``drjit.llvm`` module (CPU, LLVM JIT) or ``drjit.cuda`` (NVIDIA GPU) so that the
same code runs on either. Plain (non-differentiable) array types are used: a frame
needs no gradients, and AD types cost bookkeeping. Inside ``with differentiable():`` the
same call returns the backend's AD module (``drjit.llvm.ad``, ``drjit.cuda.ad``): every
array made there (a :class:`~envmap_core.render.Renderer` built there, its frames) is
differentiable, so that ``dr.enable_grad`` on an input and ``dr.backward`` of a loss give
its gradient (fitting a method's inputs to the truth).

numpy appears only at the boundaries: inputs are converted with
:func:`to_device`, results come back with :func:`to_numpy`.

Notes
-----
drjit's LLVM backend needs a system libLLVM 17 or newer (Debian bookworm:
``apt-get install -y libllvm19``); older ones are rejected or abort on
``llvm.minimum``. :func:`backend` turns a missing backend into a
:class:`BackendUnavailable` error that says so in one line.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import os
import types

import drjit as dr
import numpy as np

__all__ = ["BackendUnavailable", "backend", "backend_name", "differentiable", "is_differentiable", "to_device",
           "to_numpy"]

LLVM_HINT = ("drjit's LLVM backend needs libLLVM >= 17: install it "
             "(Debian/Ubuntu: apt-get install -y libllvm19) or set DRJIT_LIBLLVM_PATH")


class BackendUnavailable(RuntimeError):
    """The requested drjit backend cannot run on this machine."""


_DIFFERENTIABLE = contextvars.ContextVar("envmap_differentiable", default=False)


def _default_name() -> str:
    return os.environ.get("ENVMAP_BACKEND", "llvm")


@contextlib.contextmanager
def differentiable():
    """Within the block, :func:`backend` returns the AD module of the backend (``drjit.llvm.ad``).

    Arrays made inside are differentiable types (no gradient is tracked until
    ``dr.enable_grad``); use them inside only: device arrays cached per backend module
    (a cube map's texels) are uploaded once per module.
    """
    token = _DIFFERENTIABLE.set(True)
    try:
        yield
    finally:
        _DIFFERENTIABLE.reset(token)


def is_differentiable() -> bool:
    """True inside :func:`differentiable`."""
    return _DIFFERENTIABLE.get()


def backend(name: str | None = None) -> types.ModuleType:
    """The drjit array module for ``name`` ("llvm" or "cuda"; default ``$ENVMAP_BACKEND`` or "llvm"),
    its AD module inside :func:`differentiable`.

    Raises
    ------
    BackendUnavailable
        When the backend cannot run here (no libLLVM >= 17, no CUDA device).
    ValueError
        For another name.
    """
    return _module(name or _default_name(), _DIFFERENTIABLE.get())


@functools.cache
def _module(name: str, ad: bool) -> types.ModuleType:
    if name == "llvm":
        if not dr.has_backend(dr.JitBackend.LLVM):
            raise BackendUnavailable(LLVM_HINT)
        import drjit.llvm as module
        if ad:
            import drjit.llvm.ad as module
    elif name == "cuda":
        if not dr.has_backend(dr.JitBackend.CUDA):
            raise BackendUnavailable("drjit's CUDA backend is unavailable: no CUDA device or driver")
        import drjit.cuda as module
        if ad:
            import drjit.cuda.ad as module
    else:
        raise ValueError(f"unknown drjit backend {name!r} (expected 'llvm' or 'cuda')")
    return module


def backend_name() -> str:
    """"llvm" or "cuda": the name of the backend :func:`backend` returns by default."""
    return _default_name()


def to_device(array: np.ndarray, kind: str = "Float"):
    """A flat drjit array of type ``kind`` ("Float", "UInt32", "Int32", ...) holding ``array.ravel()``."""
    B = backend()
    dtype = {"Float": np.float32, "UInt32": np.uint32, "Int32": np.int32,
             "UInt64": np.uint64, "Bool": np.bool_}[kind]
    return getattr(B, kind)(np.ascontiguousarray(np.asarray(array, dtype=dtype).ravel()))


def to_numpy(value) -> np.ndarray:
    """A numpy copy of a drjit array (flat, or [N, 3] for a 3-vector array)."""
    array = np.array(value)
    if array.ndim == 2 and array.shape[0] in (2, 3, 4) and dr.is_array_v(value) and dr.size_v(value) in (2, 3, 4):
        array = array.T
    return array
