"""Where a run's wall time went: by phase and by scene or sweep, each adding up to the total.

Clock
-----
Wall-clock seconds from :func:`time.perf_counter` in the parent process, from the moment the
:class:`Recorder` is made to :meth:`Recorder.profile`. A run is a sequence of *stages* (the
references, the untimed cases, the timed cases, the sweeps' pages, the report's pages), each
measured whole in the parent (:meth:`Recorder.stage`). Within a stage the work reports its own
seconds by phase: a task on whichever worker ran it (a reference's render and its floor, a case's
frames and its scores), the parent around what it does itself (:meth:`Recorder.timed`).

Attribution
-----------
A stage's wall span is split among its (phase, part) cells in proportion to their reported seconds:
serially that is each task's own time (plus its share of the parent's bookkeeping); on a parallel
executor, each phase's share of the busy worker-seconds. Work done for several parts (a reference
that a scene and a sweep share) is split equally among them. A stage that reported nothing, and
the time between stages (loading and validating the scenes, planning the cases), are ``other``
(and, by part, ``whole report`` with the report-wide pages). So the phases sum to the total, and so
do the parts.

Phases (:data:`PHASES`): a reference by its kind (:data:`REFERENCE_PHASES`), ``floors`` (a grid
reference's second render at twice its grid, its own error), ``path-tracing rungs``, ``cube-map
frames`` (a renderer's set-up, the method's prepare, cold and warm frames), ``engine frames`` (an
engine method's), ``cached cases`` (results read back from :mod:`compare.engine.case_cache`), ``metrics`` (the scores, the FLIP maps, a reference's HDR-FLIP range),
``fits`` (the report's ceilings, :mod:`compare.fit.ceilings`: its fits and their own references and scores),
``images and pages`` (the report's images, error maps, charts and page), ``sweeps`` (all of a
sweep's work, its own phases in :attr:`Profile.sweep_phases`) and ``other``.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping, Sequence

from compare.engine.cases import Case, CyclesReference, GridReference, MethodCase, PathCase, PixelIntegral, Reference

__all__ = ["PHASES", "REFERENCE_PHASES", "Part", "Profile", "Recorder", "reference_phase", "case_phase"]

#: the references' phases, by kind (the order of :data:`PHASES`)
REFERENCE_PHASES = {"grid reference": "grid", "pixel-integral reference": "pixel integral",
                    "path reference": "path", "cycles reference": "cycles"}
PHASES = (*REFERENCE_PHASES, "floors", "path-tracing rungs", "cube-map frames", "engine frames", "cached cases",
          "metrics", "fits", "images and pages", "sweeps", "other")
OTHER = "other"
SWEEPS = "sweeps"
WHOLE_REPORT = "whole report"      # the part of report-wide work (its summary chart and page, the time between stages)


def reference_phase(reference: Reference) -> str:
    """The phase of rendering ``reference``: its kind's entry of :data:`REFERENCE_PHASES`."""
    if isinstance(reference, GridReference):
        return "grid reference"
    if isinstance(reference, CyclesReference):
        return "cycles reference"
    return "pixel-integral reference" if isinstance(reference, PixelIntegral) else "path reference"


def case_phase(case: Case) -> str:
    """The phase of making ``case``'s image (its scores are ``metrics``)."""
    if isinstance(case, MethodCase):
        return "engine frames" if case.engine else "cube-map frames"
    # an ImageCase, an AgreementCase: only scored
    return "path-tracing rungs" if isinstance(case, PathCase) else "metrics"


@dataclass(frozen=True)
class Part:
    """What a piece of work was for: a scene of the report (``kind = "scene"``) or a sweep (``"sweep"``)."""
    kind: str
    name: str

    def __post_init__(self):
        if self.kind not in ("scene", "sweep"):
            raise ValueError(f"kind must be scene or sweep, got {self.kind!r}")

    def __str__(self) -> str:
        return f"{self.kind} {self.name}"


@dataclass(frozen=True)
class Profile:
    """A run's wall time, seconds.

    total_s : from the start of the run to its last pages.
    phases : every phase of :data:`PHASES` (zeros included), summing to ``total_s``.
    sweep_phases : the ``sweeps`` phase by the other phases (less ``sweeps`` and ``other``; summing to it).
    by_part : ``"scene <name>"``, ``"sweep <name>"`` and ``"whole report"`` (the report-wide pages, the
        time between stages), summing to ``total_s``; in order of the run's parts.
    stages : the wall span of each stage as measured, and ``other`` (the time between them).
    """
    total_s: float
    phases: dict[str, float]
    sweep_phases: dict[str, float]
    by_part: dict[str, float]
    stages: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        return {"total_s": self.total_s, "phases": dict(self.phases), "sweep_phases": dict(self.sweep_phases),
                "by_part": dict(self.by_part), "stages": dict(self.stages), "summary": self.summary(),
                "rule": "each stage's wall span split among its phases and parts in proportion to the "
                        "seconds their work reported"}

    def line(self) -> str:
        """The one line the command line prints: ``profile:`` and :meth:`summary`."""
        return f"profile: {self.summary()}"

    def summary(self, parts: int = 3) -> str:
        """The total, the phases that took time (the references by kind, ``other`` always) and the
        ``parts`` parts that took most, e.g. ``412.3 s = references 120.1 (grid 20.3, pixel integral
        99.8) + floors 3.1 + ... + other 0.4; most: sweep offset 80.1, scene glass_sphere 60.2``."""
        references = {REFERENCE_PHASES[k]: self.phases[k] for k in REFERENCE_PHASES if self.phases.get(k)}
        terms = []
        if references:
            kinds = ", ".join(f"{kind} {seconds:.1f}" for kind, seconds in references.items())
            terms.append(f"references {sum(references.values()):.1f} ({kinds})")
        terms += [f"{phase} {self.phases[phase]:.1f}" for phase in PHASES
                  if phase not in REFERENCE_PHASES and (self.phases.get(phase) or phase == OTHER)]
        largest = sorted(((s, p) for p, s in self.by_part.items() if p != WHOLE_REPORT), reverse=True)[:parts]
        most = "; most: " + ", ".join(f"{p} {s:.1f}" for s, p in largest) if largest else ""
        return f"{self.total_s:.1f} s = " + " + ".join(terms) + most


@dataclass
class _Stage:
    name: str
    span_s: float = 0.0
    cells: dict[tuple[str, Part | None], float] = field(default_factory=dict)


class Recorder:
    """Collects a run's stages and the seconds its work reports; :meth:`profile` adds them up.

    ``part_of(case)`` says which :class:`Part` a case is for (None: none; the default); ``parts``
    are the run's parts in the order the profile lists them (others follow as they appear). The clock
    starts at ``started`` (a :func:`time.perf_counter` reading; default: when the recorder is made).
    Used in the parent process only (never pickled).
    """

    def __init__(self, part_of: Callable[[Case], Part | None] = lambda case: None, *, parts: Sequence[Part] = (),
                 started: float | None = None):
        self.started = time.perf_counter() if started is None else started
        self.part_of = part_of
        self._stages: list[_Stage] = []
        self._open: _Stage | None = None
        self._parts: dict[Part, None] = dict.fromkeys(parts)

    @contextlib.contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Measure the stage ``name`` (its wall span, in this process); stages do not nest."""
        if self._open is not None:
            raise RuntimeError(f"stage {name!r} inside stage {self._open.name!r}")
        self._open = _Stage(name)
        start = time.perf_counter()
        try:
            yield
        finally:
            self._open.span_s = time.perf_counter() - start
            self._stages.append(self._open)
            self._open = None

    def add(self, work: Mapping[str, float], parts: Sequence[Part | None] = (None,)) -> None:
        """Add ``work`` (phase -> seconds, as reported) to the open stage, split equally among the
        distinct ``parts`` it was done for."""
        if self._open is None:
            raise RuntimeError("add outside a stage")
        shared = list(dict.fromkeys(parts)) or [None]
        for part in shared:
            if part is not None:
                self._parts.setdefault(part)
        for phase, seconds in work.items():
            if phase not in PHASES:
                raise ValueError(f"unknown phase {phase!r}")
            for part in shared:
                key = (phase, part)
                self._open.cells[key] = self._open.cells.get(key, 0.0) + max(0.0, seconds) / len(shared)

    def add_cases(self, work: Mapping[str, float], cases: Sequence[Case]) -> None:
        """Add the ``work`` of a task done for ``cases`` (a reference: every case scored against it)."""
        self.add(work, [self.part_of(case) for case in cases])

    @contextlib.contextmanager
    def timed(self, phase: str, parts: Sequence[Part | None] = (None,)) -> Iterator[None]:
        """Measure work done here, in this process, for ``parts`` (inside a stage; split as :meth:`add`)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.add({phase: time.perf_counter() - start}, parts)

    def profile(self) -> Profile:
        """The profile up to now (the stages closed so far)."""
        total = time.perf_counter() - self.started
        phases = dict.fromkeys(PHASES, 0.0)
        sweep_phases = dict.fromkeys((p for p in PHASES if p not in (SWEEPS, OTHER)), 0.0)
        by_part = {str(part): 0.0 for part in self._parts}
        by_part[WHOLE_REPORT] = 0.0
        stages: dict[str, float] = {}
        unattributed = total
        for stage in self._stages:
            stages[stage.name] = stages.get(stage.name, 0.0) + stage.span_s
            unattributed -= stage.span_s
            reported = sum(stage.cells.values())
            if reported <= 0.0:
                phases[OTHER] += stage.span_s
                by_part[WHOLE_REPORT] += stage.span_s
                continue
            for (phase, part), seconds in stage.cells.items():
                share = stage.span_s * seconds / reported
                if part is not None and part.kind == "sweep":
                    sweep_phases[phase] += share
                    phases[SWEEPS] += share
                else:
                    phases[phase] += share
                by_part[WHOLE_REPORT if part is None else str(part)] += share
        phases[OTHER] += unattributed
        by_part[WHOLE_REPORT] += unattributed
        stages[OTHER] = unattributed
        return Profile(total, phases, sweep_phases, by_part, stages)
