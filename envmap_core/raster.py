"""A z-buffer triangle rasterizer on drjit arrays, producing a G-buffer.

Pipeline (one section each below):

1. **Vertex transform** -- world to camera space (:mod:`envmap_core.camera`'s frame).
2. **Near-plane clipping** -- each triangle is clipped against ``z_camera = near_clip`` into at
   most two sub-triangles, so a camera inside a room works; a sub-triangle keeps the id of the
   triangle it came from.
3. **Projection and set-up** -- screen coordinates, the screen bounding box of pixel centres,
   three edge functions and the plane of ``1 / z_camera`` over the screen.
4. **Candidate enumeration** -- (sub-triangle, row) pairs over each bounding box, then the
   conservative span of each row, then (span, pixel) pairs; each level is a flat index space
   built with a prefix sum, so the work is close to the covered area plus the rows touched,
   whatever the triangles' shapes.
5. **Depth test** -- one 64-bit ``scatter_reduce(Min)`` of ``(depth bits << 32) | triangle id``
   per covered sample: positive floats order like their bit patterns, and equal depths resolve
   to the smaller triangle id, so the result is deterministic.
6. **Resolve** -- per sample, the winning triangle's perspective-correct barycentrics at the
   sample position (the camera ray's intersection with the triangle's plane), and from them
   the G-buffer.

:func:`visibility` runs steps 1.-5. (evaluated), :func:`resolve` traces step 6., and
:func:`rasterize` does both; a renderer that resolves inside a branch on coverage resolves the
covered samples only.

Coverage is point sampled at sample centres: the samples are the pixel centres of the image
``ss`` times larger than the camera's (the sub-pixel grid of :mod:`envmap_core.camera`).
A sample lies inside a triangle when all three edge functions are >= 0 (closed triangles). Each
edge function is computed from its two end points in a canonical order (independent of the
edge's direction), so the two triangles sharing an edge evaluate exactly opposite
values: no sample on a shared edge is lost (watertight), and one on it is covered twice, which
the depth test settles. Back faces are rasterized too by default (no culling): a mirror seen
from behind and glass seen from inside need them. ``cull = "front"`` or ``"back"`` drops the
triangles seen from that side (the side the winding's normal ``cross(p1 - p0, p2 - p0)`` points
to, the G-buffer's ``front_facing``), decided once per triangle in set-up: ``"front"`` gives the
nearest back faces, the second pass of image-space refraction (Wyman 2005).

Kernels are traced once per (mesh layout, ss): camera, resolution and sizes enter as opaque
values, so moving the camera or changing the resolution reuses the compiled kernels.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import numpy as np

from .backend import backend, to_numpy
from .camera import CameraFrame

__all__ = ["DeviceMesh", "GBuffer", "SampleGrid", "Visibility", "upload_mesh", "rasterize", "visibility", "resolve",
           "sample_grid", "sample_rays", "EMPTY_KEY", "NO_OBJECT", "CULL_MODES"]

EMPTY_KEY = 0xFFFF_FFFF_FFFF_FFFF   # z-buffer value of a sample that no triangle covers
NO_OBJECT = 0xFFFF_FFFF             # object id of an uncovered sample
_SPAN_MARGIN = 1e-2                 # pixels: row spans are widened by this much (exact test follows)
CULL_MODES = ("none", "front", "back")   # which triangles rasterize() drops


# --------------------------------------------------------------------------- data

@dataclass(frozen=True)
class DeviceMesh:
    """A triangle mesh uploaded to the drjit backend (world space).

    ``positions``, ``normals``: ``Array3f`` [V]; ``uvs``: ``Array2f`` [V]; ``indices``: three
    ``UInt32`` [F] (corners of each triangle, counter-clockwise seen from the front);
    ``object_id``: ``UInt32`` [F], the object each triangle belongs to.
    """
    positions: object
    normals: object
    uvs: object
    indices: tuple
    object_id: object
    vertex_count: int
    triangle_count: int


@dataclass(frozen=True)
class GBuffer:
    """What the rasterizer saw at each sample of a ``width x height`` sample grid.

    Every field is a flat drjit array over the samples, row-major, row 0 at the top
    (index ``row * width + column``); uncovered samples hold zeros (``object_id``: NO_OBJECT).

    depth: ``Float``, z_camera of the visible surface; p_world, n_world: ``Array3f`` (the
    interpolated position and the renormalised interpolated shading normal, world);
    uv: ``Array2f``; object_id, triangle_id: ``UInt32``; mask: ``Bool`` (covered);
    front_facing: ``Bool`` (the geometric normal faces the camera).
    """
    width: int
    height: int
    depth: object
    p_world: object
    n_world: object
    uv: object
    object_id: object
    triangle_id: object
    mask: object
    front_facing: object

    def to_numpy(self) -> dict[str, np.ndarray]:
        """numpy copies shaped [height, width, ...]: depth, p_world, n_world, uv, object_id, ..."""
        shape = (self.height, self.width)
        out = {}
        for name in ("depth", "p_world", "n_world", "uv", "object_id", "triangle_id", "mask",
                     "front_facing"):
            array = to_numpy(getattr(self, name))
            out[name] = array.reshape(shape + array.shape[1:])
        out["object_id"] = out["object_id"].astype(np.int64)
        out["object_id"][~out["mask"]] = -1
        return out


@dataclass(frozen=True)
class Visibility:
    """The depth test's result on a sample grid: the nearest triangle of every sample.

    keys : UInt64 [W ss * H ss], evaluated
        Per sample (row-major, row 0 at the top), ``(depth bits << 32) | triangle id`` of the
        nearest covering triangle, :data:`EMPTY_KEY` where none covers it.
    frame : CameraFrame
        The camera the grid belongs to.
    ss : int
        Samples per pixel along each axis.
    view : SampleGrid
        ``sample_grid(frame, ss)``, made once for the frame's kernels.
    """
    keys: object
    frame: CameraFrame
    ss: int
    view: SampleGrid

    @property
    def width(self) -> int:
        """Samples per row of the grid (``frame.width * ss``)."""
        return self.frame.width * self.ss

    @property
    def height(self) -> int:
        """Rows of the grid (``frame.height * ss``)."""
        return self.frame.height * self.ss

    @property
    def mask(self):
        """Bool [W ss * H ss]: samples that a triangle covers."""
        return self.keys != EMPTY_KEY


def upload_mesh(mesh, object_id: np.ndarray | None = None) -> DeviceMesh:
    """Copy a mesh (``positions``, ``normals`` float [V, 3], ``uvs`` [V, 2], ``triangles`` int [F, 3])
    and its per-triangle object ids (int [F], default 0) to the drjit backend."""
    B = backend()
    positions = np.asarray(mesh.positions, np.float32)
    normals = np.asarray(mesh.normals, np.float32)
    uvs = np.asarray(mesh.uvs, np.float32)
    triangles = np.asarray(mesh.triangles, np.int64)
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError(f"triangles must be [F, 3], got {triangles.shape}")
    if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(positions)):
        raise ValueError("triangle indices out of range")
    if object_id is None:
        object_id = np.zeros(len(triangles), np.uint32)
    object_id = np.asarray(object_id)
    if object_id.shape != (len(triangles),):
        raise ValueError(f"object_id must be [F] = [{len(triangles)}], got {object_id.shape}")

    def vec(array, cls):
        return cls(*(B.Float(np.ascontiguousarray(array[:, k])) for k in range(array.shape[1])))

    indices = tuple(B.UInt32(np.ascontiguousarray(triangles[:, k].astype(np.uint32))) for k in range(3))
    return DeviceMesh(vec(positions, B.Array3f), vec(normals, B.Array3f), vec(uvs, B.Array2f), indices,
                      B.UInt32(np.ascontiguousarray(object_id.astype(np.uint32))),
                      len(positions), len(triangles))


@dataclass(frozen=True)
class SampleGrid:
    """The camera on the sub-pixel sample grid, as opaque drjit scalars (kernels do not bake it in).

    ``width``, ``height`` and ``focal`` are those of the sample grid (``ss`` times the camera's).
    """
    origin: object       # Array3f, world
    right: object
    up: object
    forward: object
    half_width: object   # Float, W / 2 of the sample grid
    half_height: object
    focal: object        # Float, pixels of the sample grid
    near: object         # Float, z_camera of the near plane
    width: object        # UInt32 / Int32 opaque
    height: object
    width_f: object      # Float


def sample_grid(frame: CameraFrame, ss: int) -> SampleGrid:
    """The :class:`SampleGrid` of ``frame`` with ``ss x ss`` samples per pixel."""
    B = backend()

    def vec3(v):
        return B.Array3f(*(dr.opaque(B.Float, float(c)) for c in v))

    width, height = frame.width * ss, frame.height * ss
    return SampleGrid(vec3(frame.origin), vec3(frame.right), vec3(frame.up), vec3(frame.forward),
                 dr.opaque(B.Float, width / 2), dr.opaque(B.Float, height / 2),
                 dr.opaque(B.Float, frame.focal * ss), dr.opaque(B.Float, frame.near_clip),
                 dr.opaque(B.Int32, width), dr.opaque(B.Int32, height), dr.opaque(B.Float, width))


def sample_rays(view: SampleGrid, count: int):
    """Camera rays through every sample centre, row-major (index ``row * width + column``).

    Returns
    -------
    index : B.UInt32 [S]
        The sample index.
    d : B.Array3f [S]
        World direction of the ray, not normalised: its component along ``forward`` is 1, so
        the point at depth z_camera is ``origin + z d`` (the camera's unprojection).
    """
    B = backend()
    index = dr.arange(B.UInt32, count)
    width = B.UInt32(view.width)
    row = index // width
    column = index - row * width
    x_camera = (B.Float(column) + 0.5 - view.half_width) / view.focal
    y_camera = (view.half_height - B.Float(row) - 0.5) / view.focal
    return index, dr.fma(view.right, x_camera, dr.fma(view.up, y_camera, view.forward))
# --------------------------------------------------------------------------- the pipeline

def rasterize(mesh: DeviceMesh, frame: CameraFrame, ss: int = 1, *, evaluate: bool = True,
              cull: str = "none") -> GBuffer:
    """Rasterize ``mesh`` seen by ``frame`` on the sub-pixel grid (``ss x ss`` samples per pixel).

    Parameters
    ----------
    mesh : DeviceMesh
        World-space triangles (see :func:`upload_mesh`).
    frame : CameraFrame
        The camera (:func:`envmap_core.camera.camera_frame`); ``near_clip`` is the near plane.
    ss : int
        Samples per pixel along each axis; the G-buffer is ``(W ss) x (H ss)``.
    evaluate : bool, keyword-only
        Evaluate the G-buffer now (default). ``False`` leaves the resolve pass traced but not
        run, so that a shader using the G-buffer fuses it into its own kernel.
    cull : {"none", "front", "back"}, keyword-only
        Triangles to leave out: ``"front"`` those whose front (the winding's side) faces the
        camera, ``"back"`` the others. The camera faces a triangle's front when
        ``cross(p1 - p0, p2 - p0) . (p0 - origin) < 0``: the same test as the G-buffer's
        ``front_facing``, on the unclipped triangle. With ``"front"`` the G-buffer holds the
        nearest back face of each sample (``front_facing`` is False wherever it is covered).

    Returns
    -------
    GBuffer
        drjit arrays over the ``W ss x H ss`` samples (the depth test has run either way).
    """
    gbuffer = resolve(mesh, visibility(mesh, frame, ss, cull=cull))
    if evaluate:
        dr.eval(gbuffer.depth, gbuffer.p_world, gbuffer.n_world, gbuffer.uv, gbuffer.object_id,
                gbuffer.triangle_id, gbuffer.mask, gbuffer.front_facing)
    return gbuffer


def visibility(mesh: DeviceMesh, frame: CameraFrame, ss: int = 1, *, cull: str = "none") -> Visibility:
    """Steps 1.-5. of the pipeline: the nearest triangle of every sample, evaluated.

    Same parameters as :func:`rasterize`; :func:`resolve` turns the result into a G-buffer.
    """
    if not isinstance(ss, (int, np.integer)) or ss < 1:
        raise ValueError(f"ss must be an integer >= 1, got {ss!r}")
    if cull not in CULL_MODES:
        raise ValueError(f"unknown cull mode {cull!r} (expected one of {', '.join(CULL_MODES)})")
    ss = int(ss)
    view = sample_grid(frame, ss)
    keys = _depth_test(mesh, view, frame.width * ss * frame.height * ss, cull)
    return Visibility(keys, frame, ss, view)


def resolve(mesh: DeviceMesh, visible: Visibility) -> GBuffer:
    """Step 6.: the G-buffer of the winning triangles of ``visible`` (traced, not evaluated).

    The resolve's work is traced where this is called: inside a symbolic ``dr.if_stmt`` on
    ``visible.mask`` it runs for the covered samples only (a shader's branch for the surfaces).
    """
    return _resolve(mesh, visible.view, visible.keys, visible.width, visible.height)


def _depth_test(mesh: DeviceMesh, view: SampleGrid, samples: int, cull: str = "none"):
    """UInt64 [samples]: the minimum (depth bits << 32 | triangle id) over the covering triangles."""
    B = backend()
    keys = dr.full(B.UInt64, EMPTY_KEY, samples)
    if mesh.triangle_count == 0:
        return keys
    # -- 1. vertex transform: world -> camera space
    p_camera = _to_camera(mesh.positions, view)
    dr.eval(p_camera)
    # -- 2.-3. clipped sub-triangles (two slots per triangle), keep those touching a sample
    slots = dr.arange(B.UInt32, 2 * mesh.triangle_count)
    setup = _setup(mesh, p_camera, slots, view, cull)
    alive = dr.compress(setup.valid)
    if dr.width(alive) == 0:
        return keys
    setup = _setup(mesh, p_camera, alive, view, cull)
    tri = _TriangleTable(setup)
    dr.eval(tri.arrays())
    # -- 4a. (sub-triangle, row) pairs
    rows = tri.y1 - tri.y0 + 1
    owner, local = _enumerate(rows)
    if owner is None:
        return keys
    y = dr.gather(B.Int32, tri.y0, owner) + B.Int32(local)
    x_lo, x_hi = _row_span(tri, owner, y, view)
    columns = dr.maximum(x_hi - x_lo + 1, 0)
    # one kernel for the rows' spans (an empty span has no pixel pairs below)
    dr.eval(owner, y, x_lo, columns)
    # -- 4b. (span, pixel) pairs; 5. depth test
    owner2, local2 = _enumerate(columns)
    if owner2 is None:
        return keys
    s = dr.gather(B.UInt32, owner, owner2)
    x = dr.gather(B.Int32, x_lo, owner2) + B.Int32(local2)
    y = dr.gather(B.Int32, y, owner2)
    xs, ys = B.Float(x) + 0.5, B.Float(y) + 0.5
    inside = B.Bool(True)
    for k in range(3):
        a, b, c = (dr.gather(B.Float, tri.edges[k][j], s) for j in range(3))
        inside &= dr.fma(a, xs, dr.fma(b, ys, c)) >= 0
    pa, pb, pc = (dr.gather(B.Float, tri.plane[j], s) for j in range(3))
    inv_z = dr.fma(pa, xs, dr.fma(pb, ys, pc))
    inside &= (inv_z > 0) & dr.isfinite(inv_z)
    depth = dr.rcp(inv_z)
    parent = dr.gather(B.UInt32, tri.parent, s)
    key = (B.UInt64(dr.reinterpret_array(B.UInt32, depth)) << 32) | B.UInt64(parent)
    pixel = B.UInt32(y * view.width + x)
    # plain atomics: the LLVM default (per-thread copies) bakes the buffer size into the kernel
    dr.scatter_reduce(dr.ReduceOp.Min, keys, key, pixel, active=inside, mode=dr.ReduceMode.Direct)
    dr.eval(keys)
    return keys


def _to_camera(p_world, view: SampleGrid):
    """Array3f: p_camera = (d.right, d.up, d.forward) for d = p_world - origin."""
    B = backend()
    d = p_world - view.origin
    return B.Array3f(dr.dot(d, view.right), dr.dot(d, view.up), dr.dot(d, view.forward))


@dataclass
class _Setup:
    valid: object
    parent: object
    screen: tuple    # three Array2f, screen coordinates of the sub-triangle's corners
    plane: tuple     # (pa, pb, pc): 1 / z_camera = pa x + pb y + pc over the screen
    box: tuple       # (x0, y0, x1, y1) Int32, inclusive range of sample columns / rows


def _setup(mesh: DeviceMesh, p_camera, slot, view: SampleGrid, cull: str = "none") -> _Setup:
    """Clip, project and set up the sub-triangles of the given slots (slot = 2 triangle + k);
    ``cull`` marks the sub-triangles of culled triangles invalid."""
    B = backend()
    parent = slot >> 1
    second = (slot & 1) == 1
    q = [dr.gather(B.Array3f, p_camera, dr.gather(B.UInt32, mesh.indices[k], parent)) for k in range(3)]
    near = view.near
    behind = [q[k].z < near for k in range(3)]
    n_behind = sum(B.UInt32(b) for b in behind)
    # the odd corner first (the one behind when one is, the one in front when two are), keeping the order
    odd_is = [dr.select(n_behind == 1, behind[k], ~behind[k]) for k in range(3)]
    first = dr.select(odd_is[1], B.UInt32(1), dr.select(odd_is[2], B.UInt32(2), B.UInt32(0)))
    first = dr.select((n_behind == 1) | (n_behind == 2), first, B.UInt32(0))
    a = dr.select(first == 0, q[0], dr.select(first == 1, q[1], q[2]))
    b = dr.select(first == 0, q[1], dr.select(first == 1, q[2], q[0]))
    c = dr.select(first == 0, q[2], dr.select(first == 1, q[0], q[1]))
    one = n_behind == 1
    # clip points, always interpolated from the corner in front (bitwise equal on shared edges)
    p_ab = _clip_point(dr.select(one, b, a), dr.select(one, a, b), near)
    p_ca = _clip_point(dr.select(one, c, a), dr.select(one, a, c), near)
    # slot 0: (a, b, c) | (p_ab, b, c) | (a, p_ab, p_ca); slot 1: (p_ab, c, p_ca) when one corner is behind
    two = n_behind == 2
    v0 = dr.select(second | one, p_ab, a)
    v1 = dr.select(second, c, dr.select(two, p_ab, b))
    v2 = dr.select(second | two, p_ca, c)
    valid = dr.select(second, one, n_behind < 3)
    screen = [_project(v, view) for v in (v0, v1, v2)]
    # bounding box of the sample centres (i + 0.5) inside, clamped to the grid
    lo = dr.minimum(dr.minimum(screen[0], screen[1]), screen[2])
    hi = dr.maximum(dr.maximum(screen[0], screen[1]), screen[2])
    x0 = _to_index(dr.ceil(lo.x - 0.5), view.width_f)
    x1 = _to_index(dr.floor(hi.x - 0.5), view.width_f)
    y0 = _to_index(dr.ceil(lo.y - 0.5), B.Float(view.height))
    y1 = _to_index(dr.floor(hi.y - 0.5), B.Float(view.height))
    x0, y0 = dr.maximum(x0, 0), dr.maximum(y0, 0)
    x1, y1 = dr.minimum(x1, view.width - 1), dr.minimum(y1, view.height - 1)
    area = _edge_area(screen)
    valid &= (x0 <= x1) & (y0 <= y1) & (area != 0) & dr.isfinite(area)
    if cull != "none":
        # camera space (right, up, forward) is left-handed: the cross product of camera-space
        # edges is minus the world one, so the world test n . (p0 - origin) < 0 reads > 0 here
        facing = dr.dot(dr.cross(q[1] - q[0], q[2] - q[0]), q[0]) > 0
        valid &= ~facing if cull == "front" else facing
    plane = _depth_plane(q, view)
    return _Setup(valid, parent, tuple(screen), plane, (x0, y0, x1, y1))


def _clip_point(front, back, near):
    """The point of segment front -> back at z = near (front.z >= near > back.z)."""
    t = (near - front.z) / (back.z - front.z)
    p = dr.fma(back - front, t, front)
    p.z = near
    return p


def _project(p_camera, view: SampleGrid):
    """Array2f screen position (sample grid) of camera-space points with z > 0."""
    B = backend()
    s = view.focal / p_camera.z
    return B.Array2f(dr.fma(p_camera.x, s, view.half_width), dr.fma(-p_camera.y, s, view.half_height))


def _to_index(value, limit):
    """Int32 of a float index, clamped to [-1, limit] first so huge values do not overflow."""
    B = backend()
    return B.Int32(dr.clip(value, -1.0, limit))


def _edge_area(screen):
    """Twice the signed screen area of a triangle (positive: clockwise on screen, y down)."""
    e1, e2 = screen[1] - screen[0], screen[2] - screen[0]
    return e1.x * e2.y - e1.y * e2.x


def _depth_plane(q, view: SampleGrid):
    """Coefficients (pa, pb, pc) with 1 / z_camera = pa x + pb y + pc on the triangle's plane."""
    n = dr.cross(q[1] - q[0], q[2] - q[0])
    inv_dist = dr.rcp(dr.dot(n, q[0]))
    inv_f = dr.rcp(view.focal)
    pa = n.x * inv_f * inv_dist
    pb = -n.y * inv_f * inv_dist
    pc = dr.fma(-pa, view.half_width, dr.fma(-pb, view.half_height, n.z * inv_dist))
    return pa, pb, pc


class _TriangleTable:
    """Per sub-triangle: parent id, box, three sign-folded edge functions, depth plane (evaluated)."""

    def __init__(self, setup: _Setup):
        self.parent = setup.parent
        self.x0, self.y0, self.x1, self.y1 = setup.box
        self.plane = setup.plane
        area = _edge_area(setup.screen)
        orient = dr.select(area > 0, 1.0, -1.0)
        self.edges = [_edge(setup.screen[k], setup.screen[(k + 1) % 3], orient) for k in range(3)]

    def arrays(self):
        return [self.parent, self.x0, self.y0, self.x1, self.y1, *self.plane,
                *(c for edge in self.edges for c in edge)]


def _edge(p, q, orient):
    """(a, b, c) with a x + b y + c >= 0 on the inner side of edge p -> q, computed canonically.

    The coefficients are computed from the end points in an order that does not depend on the
    edge's direction (the one with the smaller |x| + |y| first, ties lexicographic), then negated
    as needed: the neighbour across the edge gets exactly the opposite values.
    """
    swap = (dr.abs(p.x) + dr.abs(p.y) > dr.abs(q.x) + dr.abs(q.y)) | (
        (dr.abs(p.x) + dr.abs(p.y) == dr.abs(q.x) + dr.abs(q.y)) & ((p.x > q.x) | ((p.x == q.x) & (p.y > q.y))))
    first = dr.select(swap, q, p)
    second = dr.select(swap, p, q)
    dx, dy = second.x - first.x, second.y - first.y
    # E(s) = dx (s.y - first.y) - dy (s.x - first.x) = -dy s.x + dx s.y + (dy first.x - dx first.y)
    a, b = -dy, dx
    c = dy * first.x - dx * first.y
    sign = dr.select(swap, -orient, orient)
    return a * sign, b * sign, c * sign


def _row_span(tri: _TriangleTable, owner, y, view: SampleGrid):
    """Int32 (x_lo, x_hi): a conservative range of sample columns of row y inside the sub-triangle."""
    B = backend()
    ys = B.Float(y) + 0.5
    lo = B.Float(dr.gather(B.Int32, tri.x0, owner))
    hi = B.Float(dr.gather(B.Int32, tri.x1, owner))
    for k in range(3):
        a, b, c = (dr.gather(B.Float, tri.edges[k][j], owner) for j in range(3))
        rest = dr.fma(b, ys, c)
        bound = -rest / a           # a x + rest >= 0  <=>  x >= bound (a > 0) or x <= bound (a < 0)
        bound_lo = dr.ceil(bound - 0.5 - _SPAN_MARGIN)
        bound_hi = dr.floor(bound - 0.5 + _SPAN_MARGIN)
        lo = dr.select(a > 0, dr.maximum(lo, bound_lo), lo)
        hi = dr.select(a < 0, dr.minimum(hi, bound_hi), hi)
    lo = dr.clip(lo, -1.0, view.width_f)
    hi = dr.clip(hi, -1.0, view.width_f)
    return B.Int32(lo), B.Int32(hi)


def _enumerate(counts):
    """For items with ``counts`` >= 0 (Int32), the flat index space over all (item, k < count) pairs.

    Returns ``(owner, local)``: UInt32 arrays over the pairs, the item and k of each (None, None when
    there are none). Items with count 0 are skipped.
    """
    B = backend()
    counts = B.UInt32(counts)
    dr.eval(counts)
    ends = dr.cumsum(counts)       # one past each item's last pair
    dr.eval(ends)
    total = int(ends[dr.width(ends) - 1])
    if total == 0:
        return None, None
    starts = ends - counts
    # mark where each item's run starts (empty items share the start of the next one); the
    # running count of the marks, less one, is the last item starting at or before a pair:
    # the pair's owner, as an empty item always precedes the item it shares a start with
    marks = dr.zeros(B.UInt32, total)
    dr.scatter_reduce(dr.ReduceOp.Add, marks, B.UInt32(1), starts, active=starts < dr.opaque(B.UInt32, total),
                      mode=dr.ReduceMode.Direct)
    owner = dr.cumsum(marks) - 1
    dr.eval(owner)
    local = dr.arange(B.UInt32, total) - (dr.gather(B.UInt32, ends, owner) - dr.gather(B.UInt32, counts, owner))
    return owner, local


def _resolve(mesh: DeviceMesh, view: SampleGrid, keys, width: int, height: int) -> GBuffer:
    """The G-buffer from the winning triangle of each sample (perspective-correct barycentrics)."""
    B = backend()
    mask = keys != EMPTY_KEY
    tri = dr.select(mask, B.UInt32(keys & 0xFFFF_FFFF), 0)
    # the camera ray through the sample centre (forward component 1, so t = z_camera)
    _, d = sample_rays(view, width * height)
    corners = [dr.gather(B.UInt32, mesh.indices[k], tri, active=mask) for k in range(3)]
    p = [dr.gather(B.Array3f, mesh.positions, i, active=mask) for i in corners]
    # Moeller-Trumbore: barycentrics (u, v) and distance t of the ray o + t d in the plane of p0 p1 p2
    e1, e2 = p[1] - p[0], p[2] - p[0]
    pvec = dr.cross(d, e2)
    det = dr.dot(e1, pvec)
    inv_det = dr.select(det != 0, dr.rcp(det), 0)
    tvec = view.origin - p[0]
    u = dr.dot(tvec, pvec) * inv_det
    qvec = dr.cross(tvec, e1)
    v = dr.dot(d, qvec) * inv_det
    t = dr.dot(e2, qvec) * inv_det
    w = 1 - u - v
    p_world = dr.fma(p[0], w, dr.fma(p[1], u, p[2] * v))
    n = [dr.gather(B.Array3f, mesh.normals, i, active=mask) for i in corners]
    n_world = dr.fma(n[0], w, dr.fma(n[1], u, n[2] * v))
    length = dr.norm(n_world)
    n_world = dr.select(length > 0, n_world / length, dr.normalize(dr.cross(e1, e2)))
    uvs = [dr.gather(B.Array2f, mesh.uvs, i, active=mask) for i in corners]
    uv = dr.fma(uvs[0], w, dr.fma(uvs[1], u, uvs[2] * v))
    front = dr.dot(dr.cross(e1, e2), d) < 0
    object_id = dr.gather(B.UInt32, mesh.object_id, tri, active=mask)
    zero3 = B.Array3f(0)
    gbuffer = GBuffer(width, height,
                      depth=dr.select(mask, t, 0),
                      p_world=dr.select(mask, p_world, zero3),
                      n_world=dr.select(mask, n_world, zero3),
                      uv=dr.select(mask, uv, B.Array2f(0)),
                      object_id=dr.select(mask, object_id, NO_OBJECT),
                      triangle_id=dr.select(mask, tri, NO_OBJECT),
                      mask=mask,
                      front_facing=mask & front)
    return gbuffer
