"""The ground truth: Mitsuba 3 renders the scene file with true mirror, rough-conductor and dielectric BSDFs.

- :mod:`~compare.truth.translate`: the one translator from the scene model to a Mitsuba scene dict;
- :mod:`~compare.truth.groundtruth`: the integrators (the deterministic specular chain, Mitsuba's path
  tracer) and their settings;
- :mod:`~compare.truth.cache`: renders cached by content (scene digest, settings, versions);
- :mod:`~compare.truth.export`: the translation written as a Mitsuba XML file;
- :mod:`~compare.truth.variants`: which Mitsuba variant renders;
- :mod:`~compare.truth.cycles`: the second truth, Blender's Cycles on the scene's glTF export, in a
  process of its own (:mod:`~compare.truth.cycles_job` runs inside Blender).
"""
