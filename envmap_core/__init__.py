"""envmap_core: a cube-map environment-mapping renderer (drjit and numpy).

Implements the methods of the student report "Environment Mapping": the cube-face lookup
table, the constant and per-pixel eye vectors, the box-projected ("pure vector") lookup,
single-interface refraction with Heckbert's formula, and weighted mixing of sources.
It stands on its own: nothing here imports the ground-truth package ``compare``.
"""

from .scene import SceneError, Scene, load_scene, parse_scene, dump_scene, with_overrides
from .render import render

__all__ = ["SceneError", "Scene", "load_scene", "parse_scene", "dump_scene", "with_overrides"]
__all__ += ["render"]
