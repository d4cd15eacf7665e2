"""The time loop: advance a mechanical system step by step, with hooks for what callers add.

Every run of an integrator goes through :func:`run_steps` (``smem run``, the stress suite, the
profiler, the benchmarks, the conformance checks). One iteration, at most ``until - state.step``
of them:

1. ``before(state)``: untimed, may stop the loop before the step (a time budget);
2. ``integrator.step(system, state)``, timed with ``clock`` (seconds appended to ``times``) and marked as
   the stage ``integrator_other`` in the context ``step`` (:mod:`smem_core.timing`);
   an exception goes to ``failed(state, exc)``, which raises, returns a reason to stop, or
   returns None (the exception then propagates);
3. ``check(step)``: may reject the new state (a divergence, an inversion) and stop;
4. the new state is accepted, then ``after(step)`` runs (frames when ``step.frame``, progress)
   and may stop after it.

A hook returns None to go on or a reason to stop (a message, or any record the caller wants back,
such as a classification); :func:`run_steps` then returns that reason with the last accepted state. Frames are due every ``every`` steps and at ``until``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

from ..timing import stage

#: the mark of a step: what the integrator does itself, and the context of what it calls
STEP_STAGE = stage("integrator_other", context="step")


@dataclass(frozen=True)
class Step:
    """One step taken: the state before and after it (``integrator.step``'s states), its wall time [s]
    and whether a frame is due at the new state."""

    previous: Any
    state: Any
    seconds: float
    frame: bool


@dataclass(frozen=True)
class Ended:
    """How :func:`run_steps` ended: the last accepted state and the reason to stop (None: it reached
    ``until``, or the step budget ran out)."""

    state: Any
    reason: Any = None


def frame_due(step: int, every: int, until: int) -> bool:
    """Whether a frame is written at step number ``step``: every ``every`` steps (0: never) and at ``until``."""
    return every > 0 and (step % every == 0 or step == until)


def run_steps(integrator, system, state, until: int, *, every: int = 0,
              before: Callable[[Any], Any] | None = None,
              failed: Callable[[Any, Exception], Any] | None = None,
              check: Callable[[Step], Any] | None = None,
              after: Callable[[Step], Any] | None = None,
              times: list | None = None, clock: Callable[[], float] = time.perf_counter) -> Ended:
    """Step ``state`` (its ``step`` counter) up to step number ``until`` (see the module docs).

    integrator: anything with ``step(system, state) -> state``; every: steps per frame (0: no frames);
    times: a list the step times [s] are appended to (also for a step ``check`` rejects).
    """
    for _ in range(max(int(until) - int(state.step), 0)):
        if before is not None:
            reason = before(state)
            if reason is not None:
                return Ended(state, reason)
        t0 = clock()
        try:
            with STEP_STAGE:
                new = integrator.step(system, state)
        except Exception as exc:
            reason = failed(state, exc) if failed is not None else None
            if reason is None:
                raise
            return Ended(state, reason)
        seconds = clock() - t0
        if times is not None:
            times.append(seconds)
        done = Step(state, new, seconds, frame_due(new.step, every, until))
        if check is not None:
            reason = check(done)
            if reason is not None:
                return Ended(state, reason)
        state = new
        if after is not None:
            reason = after(done)
            if reason is not None:
                return Ended(state, reason)
    return Ended(state)
