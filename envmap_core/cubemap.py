"""Cube maps: the cube-face convention, the Mitsuba lat-long convention, and seamless lookups.

This is the one module that owns both conventions; everything else calls it. It holds the
:class:`CubeMap` data type, its layouts (faces, horizontal cross, lat-long) and its lookups;
reading an environment from files or making a procedural one is :mod:`envmap_core.environment`'s.

Cube faces (OpenGL ARB_texture_cube_map, D3D's face order)
----------------------------------------------------------
Faces are stored as ``float32 [6, N, N, C]`` in the order +X, -X, +Y, -Y, +Z, -Z
(:data:`FACE_NAMES`). A world direction ``r`` picks the face of its major axis ``ma``
and face coordinates ``sc``, ``tc``:

====  ==========  =====  =====
face  major axis  sc     tc
====  ==========  =====  =====
+X    rx          -rz    -ry
-X    rx          +rz    -ry
+Y    ry          +rx    +rz
-Y    ry          +rx    -rz
+Z    rz          +rx    -ry
-Z    rz          -rx    -ry
====  ==========  =====  =====

``u = (sc / |ma| + 1) / 2``, ``v = (tc / |ma| + 1) / 2``. Row 0 of a face image is v = 0,
column 0 is u = 0; texel (row i, column j) is centred at ``u = (j + 0.5) / N``,
``v = (i + 0.5) / N``.

Ties resolve x before y before z: the x face is chosen when ``|x| >= |y|`` and
``|x| >= |z|``, else the y face when ``|y| >= |z|``, else the z face. The + face is chosen
when the major component is ``>= 0``. The major component is zero only for the zero
vector, which is rejected, so the sign of a zero *minor* component (``-0.0``) never changes
the face; it only flips the sign of a zero ``sc``/``tc``, which maps to u or v = 0.5 either
way.

Horizontal cross (``4N`` wide, ``3N`` high): the middle band holds -X, +Z, +X, -Z from left
to right, +Y sits above +Z and -Y below it; every face is placed as stored (row 0 up, no
rotation), and with the table above the texels across each of the cross's 7 internal edges
are neighbours on the cube. Unused cells are 0.

Lat-long environment maps (Mitsuba 3 ``envmap``, ``src/emitters/envmap.cpp``)
-----------------------------------------------------------------------------
A world direction ``d`` has ``u = atan2(d.x, -d.z) / 2pi`` wrapped to [0, 1) and
``v = acos(d.y) / pi``: +Y is up, u = 0 at -Z, 0.25 at +X, 0.5 at +Z, 0.75 at -X. An image
``[H, W, C]`` is addressed at column ``u W - 0.5`` (texel centred, periodic) and row
``v (H - 1)`` (align-corners: row r sits at ``theta = pi r / (H - 1)``, the poles on the first
and last rows), bilinearly, without mip-maps.

Filtering
---------
``nearest`` takes the texel containing (u, v). ``bilinear`` is seamless
(ARB_seamless_cube_map): each face is padded once with a 1-texel border copied from its
neighbours, the 4 border corners being the mean of the 3 texels that meet at that cube
corner (Filament's ``libs/ibl`` approach), and is then sampled bilinearly inside the padded
face, so no tap ever crosses a face.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import drjit as dr
import numpy as np

from .backend import backend, to_device, to_numpy

__all__ = [
    "FACE_NAMES", "CubeMap",
    "direction_to_face_uv", "face_uv_to_direction", "direction_to_face_uv_dr", "face_axes",
    "texel_centres", "texel_directions", "padding_taps",
    "direction_to_equirect_uv", "equirect_uv_to_direction",
    "bilinear_footprint_dr", "bilinear_dr",
]

FACE_NAMES = ("px", "nx", "py", "ny", "pz", "nz")

# Rows S, T, N per face: sc = r.S, tc = r.T, |ma| = r.N; the inverse is r = s S + t T + N.
_FACE_FRAMES = np.array([
    [[0, 0, -1], [0, -1, 0], [1, 0, 0]],     # +X
    [[0, 0, 1], [0, -1, 0], [-1, 0, 0]],     # -X
    [[1, 0, 0], [0, 0, 1], [0, 1, 0]],       # +Y
    [[1, 0, 0], [0, 0, -1], [0, -1, 0]],     # -Y
    [[1, 0, 0], [0, -1, 0], [0, 0, 1]],      # +Z
    [[-1, 0, 0], [0, -1, 0], [0, 0, -1]],    # -Z
], dtype=np.float64)

# (cell row, cell column) of each face in the horizontal cross, face order
_CROSS_CELLS = ((1, 2), (1, 0), (0, 1), (2, 1), (1, 1), (1, 3))


# -- cube-face lookup (numpy) ------------------------------------------------------------

def _as_directions(dir_world) -> np.ndarray:
    """``dir_world`` as float64 [..., 3], rejecting NaN, Inf and zero-length directions."""
    d = np.asarray(dir_world, dtype=np.float64)
    if d.shape[-1:] != (3,):
        raise ValueError(f"expected directions of shape [..., 3], got {d.shape}")
    if np.isnan(d).any():
        raise ValueError(f"NaN direction ({int(np.isnan(d).any(-1).sum())} of {d.size // 3})")
    if np.isinf(d).any():
        raise ValueError(f"infinite direction ({int(np.isinf(d).any(-1).sum())} of {d.size // 3})")
    if (d == 0).all(-1).any():
        raise ValueError(f"zero-length direction ({int((d == 0).all(-1).sum())} of {d.size // 3})")
    return d


def _major_face(d: np.ndarray) -> np.ndarray:
    """Face index int32 [...] of directions [..., 3]: ties x before y before z, + for >= 0."""
    a = np.abs(d)
    is_x = (a[..., 0] >= a[..., 1]) & (a[..., 0] >= a[..., 2])
    is_y = ~is_x & (a[..., 1] >= a[..., 2])
    axis = np.where(is_x, 0, np.where(is_y, 1, 2))
    major = np.take_along_axis(d, axis[..., None], axis=-1)[..., 0]
    return (2 * axis + (major < 0)).astype(np.int32)


def direction_to_face_uv(dir_world) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cube face and face coordinates of world directions (the module's face table).

    Parameters
    ----------
    dir_world : array_like [..., 3]
        World-space directions, any non-zero length (1e-30 to 1e30 and beyond: the
        division by ``|ma|`` is done in float64).

    Returns
    -------
    face : np.ndarray, int32 [...]
        Face index in 0..5 (order of :data:`FACE_NAMES`).
    u, v : np.ndarray, float32 [...]
        Face coordinates, clamped to [0, 1].

    Raises
    ------
    ValueError
        For a NaN, infinite or zero-length direction, or a last axis other than 3.
    """
    d = _as_directions(dir_world)
    face = _major_face(d)
    sc, tc, ma = np.moveaxis(np.einsum("...ij,...j->...i", _FACE_FRAMES[face], d), -1, 0)
    u = np.clip((sc / ma + 1.0) * 0.5, 0.0, 1.0).astype(np.float32)
    v = np.clip((tc / ma + 1.0) * 0.5, 0.0, 1.0).astype(np.float32)
    return face, u, v


def face_uv_to_direction(face, u, v) -> np.ndarray:
    """Unit world directions of face coordinates, the inverse of :func:`direction_to_face_uv`.

    Parameters
    ----------
    face : array_like of int [...]
        Face index in 0..5.
    u, v : array_like [...]
        Face coordinates; values outside [0, 1] give directions through the face's
        extended plane.

    Returns
    -------
    np.ndarray, float64 [..., 3]
        Unit-length world directions.
    """
    face, u, v = np.broadcast_arrays(np.asarray(face), np.asarray(u, np.float64), np.asarray(v, np.float64))
    if ((face < 0) | (face > 5)).any():
        raise ValueError("face index out of range 0..5")
    frames = _FACE_FRAMES[face]
    s, t = u * 2 - 1, v * 2 - 1
    d = s[..., None] * frames[..., 0, :] + t[..., None] * frames[..., 1, :] + frames[..., 2, :]
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def face_axes(face: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The face's axes S, T, N (float64 [3] each, world): ``sc = r.S``, ``tc = r.T``, ``|ma| = r.N``.

    The point of face coordinates (u, v) on the face's plane is ``s S + t T + N`` with
    ``s = 2u - 1``, ``t = 2v - 1``.
    """
    if not 0 <= face <= 5:
        raise ValueError(f"face index {face!r} out of range 0..5")
    return tuple(axis.copy() for axis in _FACE_FRAMES[face])


def texel_centres(face_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Face coordinates (u, v) of the texel centres: float64 [N, N] each, indexed [row, column]."""
    centres = (np.arange(face_size) + 0.5) / face_size
    v, u = np.meshgrid(centres, centres, indexing="ij")
    return u, v


def texel_directions(face_size: int) -> np.ndarray:
    """Unit world directions of every texel centre of an N-texel cube map: float64 [6, N, N, 3]."""
    u, v = texel_centres(face_size)
    face = np.broadcast_to(np.arange(6)[:, None, None], (6, face_size, face_size))
    return face_uv_to_direction(face, np.broadcast_to(u, face.shape), np.broadcast_to(v, face.shape))


# -- cube-face lookup (drjit) ------------------------------------------------------------

def direction_to_face_uv_dr(d):
    """:func:`direction_to_face_uv` on drjit arrays, inside a drjit pipeline.

    Parameters
    ----------
    d : B.Array3f
        World-space directions (``B = backend()``), any non-zero length within float32's
        normal range (the JIT backends flush subnormals to zero).

    Returns
    -------
    face : B.UInt32
        Face index in 0..5, identical to the numpy version.
    u, v : B.Float
        Face coordinates in [0, 1], within 1 ulp of the numpy version. A zero or
        non-finite direction cannot raise here: it gives u = v = 0.5 on some face.
    """
    B = backend()
    ax, ay, az = dr.abs(d.x), dr.abs(d.y), dr.abs(d.z)
    is_x = (ax >= ay) & (ax >= az)
    is_y = ~is_x & (ay >= az)
    major = dr.select(is_x, d.x, dr.select(is_y, d.y, d.z))
    plus = major >= 0
    face = dr.select(is_x, B.UInt32(0), dr.select(is_y, B.UInt32(2), B.UInt32(4)))
    face += dr.select(plus, B.UInt32(0), B.UInt32(1))
    # sc and tc from the face table
    sc = dr.select(is_x, dr.select(plus, -d.z, d.z),
                   dr.select(is_y | plus, d.x, -d.x))
    tc = dr.select(is_y, dr.select(plus, d.z, -d.z), -d.y)
    ma = dr.abs(major)
    u, v = (sc / ma + 1) * 0.5, (tc / ma + 1) * 0.5
    return face, _clamp_unit(u), _clamp_unit(v)


def _clamp_unit(x):
    """``x`` clamped to [0, 1], NaN replaced by 0.5."""
    return dr.select(dr.isnan(x), 0.5, dr.clip(x, 0.0, 1.0))


# -- lat-long convention (Mitsuba envmap) ------------------------------------------------

def direction_to_equirect_uv(dir_world) -> tuple[np.ndarray, np.ndarray]:
    """Mitsuba lat-long coordinates of world directions.

    Parameters
    ----------
    dir_world : array_like [..., 3]
        World-space directions, any non-zero length.

    Returns
    -------
    u, v : np.ndarray, float64 [...]
        ``u = atan2(d.x, -d.z) / 2pi`` wrapped to [0, 1), ``v = acos(d.y) / pi`` in [0, 1].
    """
    d = _as_directions(dir_world)
    d = d / np.max(np.abs(d), axis=-1, keepdims=True)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    u = np.arctan2(d[..., 0], -d[..., 2]) / (2 * np.pi)
    u = np.where(u < 0, u + 1, u) % 1.0
    v = np.arccos(np.clip(d[..., 1], -1.0, 1.0)) / np.pi
    return u, v


def equirect_uv_to_direction(u, v) -> np.ndarray:
    """Unit world directions of Mitsuba lat-long coordinates [...] -> float64 [..., 3]."""
    theta, phi = np.pi * np.asarray(v, np.float64), 2 * np.pi * np.asarray(u, np.float64)
    return np.stack(np.broadcast_arrays(np.sin(theta) * np.sin(phi), np.cos(theta),
                                        -np.sin(theta) * np.cos(phi)), axis=-1)


def _sample_equirect(image: np.ndarray, dir_world: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a lat-long image [H, W, C] in Mitsuba's addressing -> [..., C]."""
    height, width = image.shape[:2]
    u, v = direction_to_equirect_uv(dir_world)
    # image coordinates: column periodic and texel centred, row align-corners
    x, y = u * width - 0.5, v * (height - 1)
    col = np.floor(x).astype(np.int64)
    row = np.minimum(np.floor(y).astype(np.int64), height - 2)
    wx, wy = (x - col)[..., None], (y - row)[..., None]
    col0, col1 = col % width, (col + 1) % width
    top = image[row, col0] * (1 - wx) + image[row, col1] * wx
    bottom = image[row + 1, col0] * (1 - wx) + image[row + 1, col1] * wx
    return top * (1 - wy) + bottom * wy


# -- seamless padding ----------------------------------------------------------------------

def _texel_index(u: np.ndarray, n: int) -> np.ndarray:
    """Index of the texel containing coordinate ``u`` in [0, 1] on an ``n``-texel axis."""
    return np.minimum(np.floor(u * n).astype(np.int64), n - 1)


@functools.cache
def padding_taps(face_size: int) -> np.ndarray:
    """The seamless padding rule as indices: where each texel of the padded faces comes from.

    Returns
    -------
    np.ndarray, int64 [6, N+2, N+2, 3], read-only
        Indices into the faces raveled over (face, row, column), ``[6 N N]``: a padded texel is the
        mean of its 3 taps. Inside a face the 3 are the texel itself; a border texel (corners excluded)
        names 3 times the texel of the neighbouring face hit by its centre's direction; a border corner
        names the 3 texels meeting at the cube corner: the face's inner corner texel, then the border
        texels beside the corner in its row and in its column (:attr:`CubeMap.padded_faces` sums them
        in that order).
    """
    n = int(face_size)
    index = np.zeros((6, n + 2, n + 2), dtype=np.int64)
    index[:, 1:-1, 1:-1] = np.arange(6 * n * n, dtype=np.int64).reshape(6, n, n)
    # border texels (corners excluded): the texel hit by their centre's direction
    ring = np.zeros((n + 2, n + 2), dtype=bool)
    ring[[0, -1], 1:-1] = ring[1:-1, [0, -1]] = True
    face, row, col = np.nonzero(np.broadcast_to(ring, (6, n + 2, n + 2)))
    d = face_uv_to_direction(face, (col - 0.5) / n, (row - 0.5) / n)
    other, u, v = direction_to_face_uv(d)
    index[face, row, col] = (other * n + _texel_index(v, n)) * n + _texel_index(u, n)
    taps = np.repeat(index[..., None], 3, axis=-1)
    # border corners: the 3 texels meeting at the cube corner
    for corner, inner in ((0, 1), (n + 1, n)):
        for corner_col, inner_col in ((0, 1), (n + 1, n)):
            taps[:, corner, corner_col] = np.stack([index[:, inner, inner_col], index[:, corner, inner_col],
                                                    index[:, inner, corner_col]], axis=-1)
    taps.flags.writeable = False
    return taps


def _pad_faces(faces: np.ndarray) -> np.ndarray:
    """Faces [6, N, N, C] with a 1-texel border from the neighbouring faces (:func:`padding_taps`):
    float32 [6, N+2, N+2, C]."""
    n, channels = faces.shape[1], faces.shape[3]
    flat = np.asarray(faces, dtype=np.float32).reshape(-1, channels)
    taps = padding_taps(n)
    padded = flat[taps[..., 0]]
    # border corners: mean of the 3 texels meeting at the cube corner
    for corner in (0, n + 1):
        for corner_col in (0, n + 1):
            first, second, third = (flat[taps[:, corner, corner_col, k]] for k in range(3))
            padded[:, corner, corner_col] = (first + second + third) / 3
    return padded


# -- texture filters (drjit) ----------------------------------------------------------------

def _nearest(texture, face, u, v, n: int, channels: int) -> list:
    """Texel containing (u, v) of the padded faces: list of C B.Float."""
    B = backend()
    col = dr.minimum(B.UInt32(u * n), n - 1) + 1
    row = dr.minimum(B.UInt32(v * n), n - 1) + 1
    index = (face * (n + 2) + row) * (n + 2) + col
    return [dr.gather(type(texture), texture, index * channels + k) for k in range(channels)]


def bilinear_footprint_dr(face, u, v, n, *, offset=0):
    """Where the seamless bilinear lookup of (face, u, v) reads in padded faces.

    Parameters
    ----------
    face : B.UInt32
        Face index in 0..5.
    u, v : B.Float
        Face coordinates in [0, 1].
    n : int or B.UInt32
        N, the face size (per lane for a chain of cube maps of different sizes).
    offset : int or B.UInt32, keyword-only
        Index of the first texel of the padded faces ``[6, N+2, N+2]`` in the texture (several
        cube maps in one flat array).

    Returns
    -------
    wx, wy : B.Float
        Bilinear weights along u and v, in [0, 1].
    taps : tuple of 4 B.UInt32
        Texel indices (not value indices: times C for a C-channel texture) of the 2 x 2
        footprint: (row, col), (row, col + 1), (row + 1, col), (row + 1, col + 1).
    """
    B = backend()
    # padded texel coordinates: texel k is centred at k
    size = B.Float(n)
    x, y = u * size + 0.5, v * size + 0.5
    col, row = dr.minimum(B.UInt32(x), n), dr.minimum(B.UInt32(y), n)
    stride = n + 2
    index = offset + (face * stride + row) * stride + col
    return x - B.Float(col), y - B.Float(row), (index, index + 1, index + stride, index + stride + 1)


def bilinear_dr(texture, face, u, v, n, channels: int, *, offset=0, active=True) -> list:
    """Seamless bilinear lookup inside padded faces (module docstring, *Filtering*).

    Parameters
    ----------
    texture : B.Float
        Flat padded faces ``[..., 6, N+2, N+2, C]`` (:attr:`CubeMap.padded_faces`, raveled;
        several cube maps may be concatenated, see ``offset``).
    face, u, v, n, offset
        As :func:`bilinear_footprint_dr`.
    channels : int
        C.
    active : B.Bool or bool, keyword-only
        Lanes that read; the others get 0.

    Returns
    -------
    list of C B.Float
    """
    wx, wy, taps = bilinear_footprint_dr(face, u, v, n, offset=offset)
    t00, t01, t10, t11 = ([dr.gather(type(texture), texture, tap * channels + k, active=active)
                           for k in range(channels)] for tap in taps)
    return [dr.lerp(dr.lerp(a, b, wx), dr.lerp(c, d, wx), wy) for a, b, c, d in zip(t00, t01, t10, t11)]


_FILTERS = {"nearest": _nearest, "bilinear": bilinear_dr}


# -- the cube map ---------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class CubeMap:
    """A cube map of 6 square faces in the module's face convention.

    Equality is identity (the faces are arrays); ``faces`` is a read-only float32 copy.
    """

    faces: np.ndarray  # float32 [6, N, N, C], face order FACE_NAMES, row 0 at v = 0

    def __post_init__(self):
        faces = np.array(self.faces, dtype=np.float32)
        if faces.ndim != 4 or faces.shape[0] != 6 or faces.shape[1] != faces.shape[2] or 0 in faces.shape:
            raise ValueError(f"cube map faces must have shape [6, N, N, C], got {faces.shape}")
        if not np.isfinite(faces).all():
            raise ValueError(f"cube map faces: {int((~np.isfinite(faces)).sum())} NaN/Inf values")
        faces.flags.writeable = False
        object.__setattr__(self, "faces", faces)

    @property
    def face_size(self) -> int:
        """N, the edge length of a face in texels."""
        return self.faces.shape[1]

    @property
    def channels(self) -> int:
        """C, the number of channels."""
        return self.faces.shape[3]

    # -- constructors and layouts --

    @classmethod
    def from_faces(cls, faces) -> CubeMap:
        """A cube map of faces ``[6, N, N, C]`` (order :data:`FACE_NAMES`)."""
        return cls(faces)

    @classmethod
    def from_cross(cls, image) -> CubeMap:
        """A cube map cut from a horizontal cross ``[3N, 4N, C]`` (layout in the module docstring)."""
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[0] * 4 != image.shape[1] * 3 or image.shape[0] % 3:
            raise ValueError(f"a horizontal cross must have shape [3N, 4N, C], got {image.shape}")
        n = image.shape[0] // 3
        return cls(np.stack([image[r * n:(r + 1) * n, c * n:(c + 1) * n] for r, c in _CROSS_CELLS]))

    def to_cross(self) -> np.ndarray:
        """The faces laid out as a horizontal cross: float32 [3N, 4N, C], unused cells 0."""
        n = self.face_size
        cross = np.zeros((3 * n, 4 * n, self.channels), dtype=np.float32)
        for face, (r, c) in zip(self.faces, _CROSS_CELLS):
            cross[r * n:(r + 1) * n, c * n:(c + 1) * n] = face
        return cross

    @classmethod
    def from_equirect(cls, image, face_size: int, *, supersample: int = 1) -> CubeMap:
        """Resample a Mitsuba lat-long image into a cube map.

        Parameters
        ----------
        image : array_like [H, W, C]
            Lat-long image in Mitsuba's convention (module docstring), H >= 2.
        face_size : int
            N, the face size of the result.
        supersample : int, keyword-only
            Each texel is the mean of ``supersample**2`` bilinear lookups on a regular
            sub-texel grid. The default 1 takes the value at the texel centre, which is what
            a point lookup (Mitsuba's) converges to; use 2 or more against aliasing when the
            lat-long image has much finer detail than the cube texels.

        Returns
        -------
        CubeMap
            Faces float32 [6, N, N, C].
        """
        image = np.asarray(image, dtype=np.float32)
        if image.ndim != 3 or image.shape[0] < 2 or image.shape[1] < 1:
            raise ValueError(f"a lat-long image must have shape [H >= 2, W, C], got {image.shape}")
        u, v = texel_centres(face_size * supersample)
        faces = np.stack([_sample_equirect(image, face_uv_to_direction(f, u, v)) for f in range(6)])
        faces = faces.reshape(6, face_size, supersample, face_size, supersample, -1).mean(axis=(2, 4))
        return cls(faces)

    def to_equirect(self, width: int, height: int, *, filter: str = "bilinear") -> np.ndarray:
        """The cube map sampled on a Mitsuba lat-long grid: float32 [height, width, C].

        Row r looks at ``theta = pi r / (height - 1)``, column c at ``u = (c + 0.5) / width``.
        """
        if width < 1 or height < 2:
            raise ValueError(f"a lat-long image needs width >= 1 and height >= 2, got {width} x {height}")
        v, u = np.meshgrid(np.arange(height) / (height - 1), (np.arange(width) + 0.5) / width, indexing="ij")
        return self.sample(equirect_uv_to_direction(u, v), filter=filter)

    # -- lookups --

    def sample(self, dir_world, filter: str = "bilinear") -> np.ndarray:
        """Look up world directions (numpy in and out, through :meth:`sample_dr`).

        Parameters
        ----------
        dir_world : array_like [..., 3]
            World-space directions, any non-zero finite length.
        filter : {"bilinear", "nearest"}
            Seamless bilinear or nearest texel.

        Returns
        -------
        np.ndarray, float32 [..., C]
        """
        d = _as_directions(dir_world)
        shape = d.shape[:-1]
        if d.size == 0:                                      # drjit arrays cannot be empty
            return np.zeros((*shape, self.channels), dtype=np.float32)
        d = d.reshape(-1, 3)
        d = d / np.max(np.abs(d), axis=-1, keepdims=True)   # into float32's range
        B = backend()
        values = self.sample_dr(B.Array3f(*(to_device(d[:, k]) for k in range(3))), filter=filter)
        channels = [values.x, values.y, values.z] if self.channels == 3 else values
        return np.stack([to_numpy(c) for c in channels], axis=-1).reshape(*shape, self.channels)

    def sample_dr(self, d, filter: str = "bilinear"):
        """Look up world directions inside a drjit pipeline (no numpy round trip).

        Parameters
        ----------
        d : B.Array3f
            World-space directions (``B = backend()``), non-zero, finite, at least one.
        filter : {"bilinear", "nearest"}
            Seamless bilinear or nearest texel.

        Returns
        -------
        B.Array3f when C == 3, else a list of C B.Float.
        """
        if filter not in _FILTERS:
            raise ValueError(f"unknown filter {filter!r} (expected one of {', '.join(_FILTERS)})")
        face, u, v = direction_to_face_uv_dr(d)
        values = _FILTERS[filter](self._texture_dr(), face, u, v, self.face_size, self.channels)
        return backend().Array3f(*values) if self.channels == 3 else values

    def _texture_dr(self):
        """The padded faces [6, N+2, N+2, C] as one flat device array, uploaded once per backend."""
        cache = self.__dict__.setdefault("_device_textures", {})
        B = backend()
        if B.__name__ not in cache:
            cache[B.__name__] = to_device(self.padded_faces)
        return cache[B.__name__]

    @functools.cached_property
    def padded_faces(self) -> np.ndarray:
        """The faces with their seamless 1-texel border: float32 [6, N+2, N+2, C].

        A border texel is the neighbouring face's texel that its centre's direction falls in; a
        border corner is the mean of the 3 texels meeting at the cube corner (ARB_seamless_cube_map).
        Bilinear filtering inside a padded face is the seamless filter.
        """
        return _pad_faces(self.faces)
