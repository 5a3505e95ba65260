"""Adam (Kingma and Ba 2015) on a small vector of parameters, with a cosine learning-rate schedule.

The fitted inputs are a handful of numbers (a box's centre and half sizes), so the optimizer
works on numpy vectors on the host: the gradient of each step comes back from drjit as a few
floats. Each parameter has its own learning rate (its units differ: world units for a centre,
log units for a size), scaled by the schedule, and parameters of one kind may share their second
moment (``groups``: the three coordinates of a centre are one vector, so a coordinate the image
hardly constrains is not given steps as long as the others').

References
----------
D. P. Kingma, J. Ba, "Adam: A Method for Stochastic Optimization", ICLR 2015 (Algorithm 1).
I. Loshchilov, F. Hutter, "SGDR: Stochastic Gradient Descent with Warm Restarts", ICLR 2017
(the cosine schedule, without restarts).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["AdamState", "adam_start", "adam_step", "cosine_rate"]

BETA1 = 0.9      # Kingma and Ba's defaults
BETA2 = 0.999
EPSILON = 1e-8


@dataclass(frozen=True)
class AdamState:
    """The moments after ``step`` updates: ``m`` and ``v``, float64 [P] (the first and second)."""
    m: np.ndarray
    v: np.ndarray
    step: int = 0


def adam_start(size: int) -> AdamState:
    """The state before the first update of ``size`` parameters."""
    return AdamState(np.zeros(size), np.zeros(size), 0)


def adam_step(x: np.ndarray, gradient: np.ndarray, state: AdamState, rate, *,
              groups=None) -> tuple[np.ndarray, AdamState]:
    """One Adam update of ``x`` (float64 [P]) down ``gradient`` (float64 [P]) with learning rate
    ``rate`` (a number or float64 [P]): the new ``x`` and state (Algorithm 1, bias-corrected).

    ``groups`` (int [P], optional) shares the second moment among the parameters of a group (the mean
    of their squared gradients): the group's step is scaled as one vector, so that a parameter whose
    gradient is a small part of its group's moves by that part (Adam's per-parameter scaling, None,
    gives every parameter steps as long as the rate, a nearly flat direction's noise included)."""
    gradient = np.asarray(gradient, np.float64)
    t = state.step + 1
    m = BETA1 * state.m + (1 - BETA1) * gradient
    squared = gradient ** 2
    if groups is not None:      # each parameter gets its group's mean
        groups = np.asarray(groups)
        squared = (np.bincount(groups, squared) / np.bincount(groups))[groups]
    v = BETA2 * state.v + (1 - BETA2) * squared
    m_hat, v_hat = m / (1 - BETA1 ** t), v / (1 - BETA2 ** t)
    return np.asarray(x, np.float64) - rate * m_hat / (np.sqrt(v_hat) + EPSILON), AdamState(m, v, t)


def cosine_rate(step: int, steps: int, *, final: float = 0.02) -> float:
    """The schedule's factor at ``step`` of ``steps`` (0-based): 1 at the first step, decaying along
    half a cosine to ``final`` at the last (a step that shrinks as the fit settles)."""
    if steps <= 1:
        return 1.0
    return final + (1.0 - final) * 0.5 * (1.0 + math.cos(math.pi * step / (steps - 1)))
