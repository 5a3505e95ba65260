"""The ``procedural = "sky"`` environment: Mitsuba's ``sunsky`` emitter baked into an equirect.

This is the one place where ``envmap_core`` uses Mitsuba, imported on first use only, so the
cube-map renderer runs without it for every other environment. The bake evaluates the sky
(``sun_scale = 0``) at ``samples x samples`` directions inside each texel of a Mitsuba lat-long
image and averages them. The sun's disc (0.5358 degrees, Mitsuba's default aperture) is far
smaller than a texel, so point samples would miss it or hit it at full radiance: instead its
radiance times its solid angle is deposited into the texel that contains the sun's direction,
which keeps its energy (the sun becomes one bright texel). ``sunsky`` is Z-up in its own frame;
world is Y-up: ``d_local = (d.x, -d.z, d.y)``.
"""

from __future__ import annotations

import functools

import numpy as np

from .scene import Sky

__all__ = ["bake_sky"]


@functools.lru_cache(maxsize=8)
def bake_sky(sky: Sky, samples: int = 4) -> np.ndarray:
    """float32 [H, W, 3] linear equirect (Mitsuba lat-long, row 0 = zenith) of the sky."""
    import mitsuba as mi
    current = mi.variant()
    if not current:
        mi.set_variant("llvm_ad_rgb", "cuda_ad_rgb")
    elif current.startswith("scalar"):
        # the bake is vectorised: under a JIT variant, the caller's scalar one restored after it
        with mi.util.scoped_set_variant("llvm_ad_rgb", "cuda_ad_rgb"):
            return _bake(sky, samples)
    return _bake(sky, samples)


def _bake(sky: Sky, samples: int) -> np.ndarray:
    import drjit as dr
    import mitsuba as mi
    width, height = sky.resolution
    sun_world = np.asarray(sky.sun_direction, float) / np.linalg.norm(sky.sun_direction)

    def evaluate(dir_world, **scales):
        emitter = mi.load_dict({"type": "sunsky", "turbidity": sky.turbidity,
                                "sun_direction": _world_to_local(sun_world).tolist(), **scales})
        local = _world_to_local(dir_world)
        si = dr.zeros(mi.SurfaceInteraction3f, len(local))
        si.wi = -mi.Vector3f(local[:, 0], local[:, 1], local[:, 2])
        return np.array(emitter.eval(si)).T

    sky_radiance = evaluate(_texel_directions(width, height, samples), sun_scale=0.0)
    image = sky_radiance.reshape(height, samples, width, samples, 3).mean(axis=(1, 3))
    if sun_world[1] > 0:   # below the horizon the sunsky model has no sun
        row, col, texel_solid_angle = _containing_texel(sun_world, width, height)
        sun_radiance = evaluate(sun_world[None], sky_scale=0.0)[0]
        image[row, col] += sun_radiance * _SUN_SOLID_ANGLE / texel_solid_angle
    return image.astype(np.float32)


_SUN_SOLID_ANGLE = 2 * np.pi * (1 - np.cos(np.radians(0.5358 / 2)))   # Mitsuba's default sun aperture


def _containing_texel(dir_world: np.ndarray, width: int, height: int) -> tuple[int, int, float]:
    """Row, column and solid angle (sr) of the lat-long texel nearest to a unit direction."""
    theta = np.arccos(np.clip(dir_world[1], -1, 1))
    phi = np.arctan2(dir_world[0], -dir_world[2]) % (2 * np.pi)
    row = int(np.clip(np.rint(theta / np.pi * (height - 1)), 1, height - 2))
    col = int(np.floor(phi / (2 * np.pi) * width)) % width
    solid_angle = (2 * np.pi / width) * (np.pi / (height - 1)) * np.sin(np.pi * row / (height - 1))
    return row, col, float(solid_angle)


def _texel_directions(width: int, height: int, samples: int) -> np.ndarray:
    """Unit directions [H*s*W*s, 3] on a sub-texel grid of the lat-long image (row r at theta = pi r/(H-1))."""
    offsets = (np.arange(samples) + 0.5) / samples - 0.5
    rows = np.clip((np.arange(height)[:, None] + offsets).ravel(), 0, height - 1)
    cols = (np.arange(width)[:, None] + offsets + 0.5).ravel()
    theta, phi = np.meshgrid(np.pi * rows / (height - 1), 2 * np.pi * cols / width, indexing="ij")
    return np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], -1).reshape(-1, 3)


def _world_to_local(d: np.ndarray) -> np.ndarray:
    return np.stack([d[..., 0], -d[..., 2], d[..., 1]], -1)
