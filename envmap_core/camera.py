"""The pinhole camera, with Mitsuba's exact ``perspective`` conventions.

This module owns the camera convention; both renderers go through it.

Spaces
------
- world: right-handed, +Y up.
- camera: ``p_camera = (d.right, d.up, d.forward)`` for ``d = p_world - origin``, with
  ``forward = normalize(target - origin)``, ``right = normalize(cross(forward, up_hint))`` (as
  gluLookAt and Mitsuba's ``look_at``) and ``up = cross(right, forward)``. ``z_camera`` is the
  depth along the viewing axis (positive in front). This is the seed's "image space", whose
  eye vector towards the camera is (0, 0, -1).
- screen: continuous pixel coordinates ``p_screen = (x, y)``; x grows to the right, y grows
  downwards, row 0 is the top row. Pixel (i, j) (column i, row j) spans [i, i+1) x [j, j+1) and
  its centre is (i + 0.5, j + 0.5).

Projection (fov is horizontal, as Mitsuba's default ``fov_axis = "x"``): with
``f = (W / 2) / tan(fov / 2)`` for both axes,
``x = W/2 + f x_camera / z_camera`` and ``y = H/2 - f y_camera / z_camera``.

Sub-pixel grid: ``ss x ss`` samples per pixel at offsets ``(k + 0.5) / ss``, k = 0..ss-1, i.e. the
pixel centres of the image at ``ss`` times the resolution; :func:`downsample` averages them back.
Both renderers use this same grid.

Notes
-----
The seed's II.D reconstructs the image-space point from the screen position and a z-buffer that
stores ``MAXINT * z`` over an image plane at distance d. Here the z-buffer stores ``z_camera``
itself (linear depth) and the image plane sits at distance ``f`` pixels, so the same
reconstruction is :func:`unproject`: ``x_camera = (x - W/2) z / f``, ``y_camera = -(y - H/2) z / f``.
The seed's integer depth scale cancels out; its d plays the role of ``f``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scene import Camera

__all__ = ["CameraFrame", "camera_frame", "world_to_camera", "camera_to_world", "project",
           "unproject", "screen_samples", "pixel_rays", "downsample"]


@dataclass(frozen=True)
class CameraFrame:
    """The camera's derived state, computed once from a :class:`~envmap_core.scene.Camera`."""
    origin: np.ndarray      # float64 [3], world
    right: np.ndarray       # float64 [3], world, unit
    up: np.ndarray          # float64 [3], world, unit
    forward: np.ndarray     # float64 [3], world, unit
    width: int
    height: int
    focal: float            # f, pixels
    near_clip: float

    @property
    def rotation(self) -> np.ndarray:
        """float64 [3, 3] whose rows are right, up, forward: p_camera = rotation @ (p_world - origin)."""
        return np.stack([self.right, self.up, self.forward])


def camera_frame(camera: Camera) -> CameraFrame:
    """The orthonormal frame, focal length and image size of ``camera``."""
    origin = np.asarray(camera.origin, float)
    forward = np.subtract(camera.target, origin)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, camera.up)
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    width, height = camera.resolution
    focal = (width / 2) / np.tan(np.radians(camera.fov) / 2)
    return CameraFrame(origin, right, up, forward, width, height, float(focal), camera.near_clip)


def world_to_camera(frame: CameraFrame, p_world: np.ndarray) -> np.ndarray:
    """p_camera [..., 3] of world points [..., 3]."""
    return (np.asarray(p_world, float) - frame.origin) @ frame.rotation.T


def camera_to_world(frame: CameraFrame, p_camera: np.ndarray) -> np.ndarray:
    """p_world [..., 3] of camera-space points [..., 3]."""
    return np.asarray(p_camera, float) @ frame.rotation + frame.origin


def project(frame: CameraFrame, p_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Screen position [..., 2] (pixels) and depth z_camera [...] of world points [..., 3]."""
    p_camera = world_to_camera(frame, p_world)
    z = p_camera[..., 2]
    x = frame.width / 2 + frame.focal * p_camera[..., 0] / z
    y = frame.height / 2 - frame.focal * p_camera[..., 1] / z
    return np.stack([x, y], -1), z


def unproject(frame: CameraFrame, p_screen: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """p_camera [..., 3] of the point at screen position [..., 2] and depth z_camera [...]."""
    p_screen = np.asarray(p_screen, float)
    depth = np.broadcast_to(np.asarray(depth, float), p_screen.shape[:-1])
    x = (p_screen[..., 0] - frame.width / 2) * depth / frame.focal
    y = -(p_screen[..., 1] - frame.height / 2) * depth / frame.focal
    return np.stack([x, y, depth], -1)


def screen_samples(frame: CameraFrame, ss: int = 1) -> np.ndarray:
    """float64 [H*ss, W*ss, 2]: the sub-pixel sample positions (x, y) in pixels, row 0 at the top."""
    if ss < 1:
        raise ValueError(f"ss must be >= 1, got {ss}")
    x = (np.arange(frame.width * ss) + 0.5) / ss
    y = (np.arange(frame.height * ss) + 0.5) / ss
    return np.stack(np.meshgrid(x, y, indexing="xy"), -1)


def pixel_rays(frame: CameraFrame, ss: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Ray origins and unit directions, world, float64 [H*ss, W*ss, 3] each, through the sub-pixel grid.

    The origins sit on the near plane (z_camera = near_clip), as Mitsuba's perspective sensor's.
    """
    p_camera = unproject(frame, screen_samples(frame, ss), np.ones(()))
    dir_world = p_camera @ frame.rotation
    dir_world /= np.linalg.norm(dir_world, axis=-1, keepdims=True)
    # Mitsuba starts each ray at near_clip / cos(angle to the axis) along it: on the near plane
    t_near = frame.near_clip / (dir_world @ frame.forward)
    return frame.origin + t_near[..., None] * dir_world, dir_world


def downsample(image: np.ndarray, ss: int) -> np.ndarray:
    """The box-filtered average [H, W, ...] of an image rendered on the sub-pixel grid [H*ss, W*ss, ...]."""
    if ss == 1:
        return image
    height, width = image.shape[0] // ss, image.shape[1] // ss
    blocks = image.reshape(height, ss, width, ss, *image.shape[2:])
    return blocks.mean(axis=(1, 3), dtype=np.float64).astype(image.dtype)
