"""The ``procedural = "sky"`` environment: Mitsuba's ``sunsky`` emitter baked into an equirect.

This is the one place where ``envmap_core`` uses Mitsuba, imported on first use only, so the
cube-map renderer runs without it for every other environment. The bake evaluates the emitter
at ``samples x samples`` directions inside each texel of a Mitsuba lat-long image and averages
them, so the sun's small disc keeps its energy. ``sunsky`` is Z-up in its own frame; world is
Y-up: ``d_local = (d.x, -d.z, d.y)``.
"""

from __future__ import annotations

import functools

import numpy as np

from .scene import Sky

__all__ = ["bake_sky"]


@functools.lru_cache(maxsize=8)
def bake_sky(sky: Sky, samples: int = 4) -> np.ndarray:
    """float32 [H, W, 3] linear equirect (Mitsuba lat-long, row 0 = zenith) of the sky."""
    import drjit as dr
    import mitsuba as mi
    if not mi.variant():
        mi.set_variant("llvm_ad_rgb", "scalar_rgb")
    width, height = sky.resolution
    dir_world = _texel_directions(width, height, samples)
    emitter = mi.load_dict({"type": "sunsky", "turbidity": sky.turbidity,
                            "sun_direction": _world_to_local(np.asarray(sky.sun_direction, float))})
    si = dr.zeros(mi.SurfaceInteraction3f, len(dir_world))
    local = _world_to_local(dir_world)
    si.wi = -mi.Vector3f(local[:, 0], local[:, 1], local[:, 2])
    radiance = np.array(emitter.eval(si)).T.reshape(height, samples, width, samples, 3)
    return radiance.mean(axis=(1, 3)).astype(np.float32)


def _texel_directions(width: int, height: int, samples: int) -> np.ndarray:
    """Unit directions [H*s*W*s, 3] on a sub-texel grid of the lat-long image (row r at theta = pi r/(H-1))."""
    offsets = (np.arange(samples) + 0.5) / samples - 0.5
    rows = np.clip((np.arange(height)[:, None] + offsets).ravel(), 0, height - 1)
    cols = (np.arange(width)[:, None] + offsets + 0.5).ravel()
    theta, phi = np.meshgrid(np.pi * rows / (height - 1), 2 * np.pi * cols / width, indexing="ij")
    return np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], -1).reshape(-1, 3)


def _world_to_local(d: np.ndarray) -> np.ndarray:
    return np.stack([d[..., 0], -d[..., 2], d[..., 1]], -1)
