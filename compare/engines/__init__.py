"""Real engines: the scene exported to glTF, engines that render it, images from any renderer scored.

- :mod:`~compare.engines.gltf`: a scene as glTF 2.0 (camera, the cube-map renderer's triangles,
  materials) with its environment's six linear faces and a sidecar JSON stating their convention;
- :mod:`~compare.engines.page`: the page of an image from any renderer, scored against the truth
  (``envmap-compare score``; the scoring itself is the case engine's, :class:`compare.engine.cases.ImageCase`).
- engines as methods: a renderer that draws the whole frame itself (a
  :class:`~envmap_core.methods.Method` with a ``frame`` hook) gets the same cases, references, scores
  and report rows as a cube-map method: :func:`command_engine` makes one of any command that renders
  the exported glTF into an EXR (:mod:`~compare.engines.command`); three.js and Babylon.js in
  headless Chromium are shipped (:mod:`~compare.engines.webgl`, :mod:`~compare.engines.browser`),
  registered as a user's plug-in is: the package's ``envmap_compare.methods`` entry point.
"""

from compare.engines.command import command_engine

__all__ = ["command_engine"]
