"""The case engine: every image made and scored for the report, the sweeps and the check.

- :mod:`~compare.engine.cases`: the data, ``GridReference | PixelIntegral | PathReference |
  CyclesReference`` and ``MethodCase | PathCase | ImageCase | AgreementCase``, and
  :class:`~compare.engine.cases.CaseResult`;
- :mod:`~compare.engine.plans`: the report's, a sweep's and the check's cases (the only place
  that builds cases);
- :mod:`~compare.engine.run`: renderers, references and :func:`~compare.engine.run.run_cases`;
- :mod:`~compare.engine.selection`: what a run measures (settings, scene files, method variants);
- :mod:`~compare.engine.executors`: where cases run (this process or a Dask cluster);
- :mod:`~compare.engine.timing`: the frame clock, the path-tracing ladder and equal-time comparisons;
- :mod:`~compare.engine.progress`: the progress bar of a run;
- :mod:`~compare.engine.profile`: where a run's wall time went, by phase and by scene or sweep;
- :mod:`~compare.engine.case_cache`: the case results a rerun reads back instead of making them.

The names of :mod:`~compare.engine.run` are the package's: ``engine.run_cases``, ``engine.MethodCase``.
"""

from compare.engine.run import *  # noqa: F401,F403  (the engine's API)
from compare.engine.run import __all__  # noqa: F401
