"""The contract of a compiled policy stage: the part of a covariance policy that needs the innovation.

A stage is a :class:`localization.jit.Kernel` of :func:`stage_signature`::

    stage(y, S0, R, bias, R_nominal, p) -> (R, use, gate_nis, gate_threshold)

for one range: its innovation ``y`` (before the bias correction), H P H^T ``S0``, the R the chain
gave it so far, the chain's ``bias``, the nominal variance sigma^2 and the stage's parameters
``p`` (:data:`N_PARAMS` floats). It returns the R it decides, ``use`` 1.0 or 0.0, and, for a range
it rejects, the two numbers ``policies.gate_reason`` reads (NaN otherwise). The filter loop calls it
as a numba first-class function, as it calls a motion model's prediction, so one compiled loop
serves every stage: a new gate is a kernel, a ``Policy`` whose ``stage()`` returns a :class:`Stage`
of it, and the policy's registry line. Imports nothing heavy, so the command line reads
``localization.policies.POLICIES`` without numba.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from data.errors import UserError
from localization.jit import Kernel, kernel

N_STAGES = 4  # the most a chain may hold (the loop's signature is fixed: the rest are no_stage)
N_PARAMS = 3


def stage_signature(numba):
    t = numba.types
    f = t.float64
    return t.UniTuple(f, 4)(f, f, f, f, f, t.float64[::1])


@kernel(stage_signature)
def no_stage(y, S0, R, bias, R_nominal, p):
    """What fills a chain's unused stage slots (never called: the loop runs as many as it has)."""
    return R, 1.0, math.nan, math.nan


class Stage(NamedTuple):
    """One compiled stage and the parameters it reads (up to :data:`N_PARAMS` floats)."""

    function: Kernel
    params: tuple[float, ...]


class Stages(NamedTuple):
    """A chain's stages as the loop reads them: their functions (compiled, or plain Python) padded
    to :data:`N_STAGES` with :func:`no_stage`, and their parameters (n, :data:`N_PARAMS`)."""

    functions: tuple
    params: np.ndarray


def bind(stages: list[Stage], native: bool) -> Stages:
    """The stages for the loop, each run compiled (``native``) or as plain Python."""
    if len(stages) > N_STAGES:
        raise UserError(f"a policy chain may hold at most {N_STAGES} gates or M-estimators, not {len(stages)}")
    pick = [s.function.native if native else s.function.python for s in stages]
    pad = no_stage.native if native else no_stage.python
    params = np.zeros((len(stages), N_PARAMS))
    for k, s in enumerate(stages):
        params[k, : len(s.params)] = s.params
    return Stages(tuple(pick + [pad] * (N_STAGES - len(stages))), params)


@kernel()
def run_stages(stages, y, S0, R, bias, R_nominal):
    """Run a chain's stages in order on one range whose state-independent part gave (R, bias); returns
    (R, use, gate_nis, gate_threshold): each stage sees the R of the one before it, and a range any
    stage rejects is not used (the last rejecting stage's numbers are kept)."""
    use = True
    gate_nis = math.nan
    gate_thr = math.nan
    for k in range(stages.params.shape[0]):
        R, ok, nis, thr = stages.functions[k](y, S0, R, bias, R_nominal, stages.params[k])
        if ok == 0.0:
            use = False
            gate_nis = nis
            gate_thr = thr
    return R, use, gate_nis, gate_thr
