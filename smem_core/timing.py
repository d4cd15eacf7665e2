"""Stage marks: named spans of the core's work that a :class:`Recorder` times when one is installed.

The core marks its stages once, where they are::

    @stage("factorisation")
    def factorize(A, ...): ...

    with stage(f"writer:{w.type}"):
        w.write_frame(k, t, q)

and a caller that wants the times (the step profiler, ``smem profile``) installs a recorder
for the duration of a run::

    rec = Recorder()
    with recording(rec):
        simulate(...)
    rec.table("step")   # {stage: {"seconds", "calls", "inclusive_seconds"}}

With no recorder installed a marked call costs one extra Python call and a module-level
``None`` check (about 0.1 µs; no clock is read): mark stages, not per-point work. Times are *exclusive*: the time of a marked span inside another is subtracted from the
outer one, so the stages of a span add up to its time; ``inclusive_seconds`` keeps the time with
what a stage calls (outermost calls of that stage only). A mark with ``context=`` (``"step"``,
``"setup"``) files itself and everything it calls under that context; marks outside any context
are filed under the recorder's ``outside`` name. One recorder is active per process (the marks
are not meant for threads running marked code concurrently).
"""
from __future__ import annotations

import functools
import time
from collections import defaultdict
from typing import Callable

#: the installed recorder; None: marks cost a check only
_active: "Recorder | None" = None


class Recorder:
    """Exclusive and inclusive seconds and call counts per (context, stage).

    outside: the context of marks that run outside any context; on_context_end(context, seconds):
    called when a mark that opened a context ends (seconds: its wall time).
    """

    def __init__(self, outside: str = "other", on_context_end: Callable[[str, float], None] | None = None):
        self.outside = outside
        self.on_context_end = on_context_end
        self.self_time: dict[tuple[str, str], float] = defaultdict(float)
        self.inclusive: dict[tuple[str, str], float] = defaultdict(float)
        self.calls: dict[tuple[str, str], int] = defaultdict(int)
        self._stack: list[list] = []  # [name, seconds of marked callees, mark]
        self._contexts: list[str] = []

    @property
    def context(self) -> str:
        """The context marks are filed under now."""
        return self._contexts[-1] if self._contexts else self.outside

    @property
    def current(self) -> str | None:
        """The name of the innermost open mark (None outside every mark)."""
        return self._stack[-1][0] if self._stack else None

    def enter(self, mark: "stage") -> list:
        name = mark.under.get(self.current, mark.name) if mark.under else mark.name
        if mark.context is not None:
            self._contexts.append(mark.context)
        frame = [name, 0.0, mark, time.perf_counter()]
        self._stack.append(frame)
        return frame

    def exit(self, frame: list) -> None:
        dt = time.perf_counter() - frame[3]
        if not self._stack or self._stack[-1] is not frame:
            return  # installed or swapped inside an open mark: nothing consistent to record
        self._stack.pop()
        name, mark = frame[0], frame[2]
        key = (self.context, name)
        self.self_time[key] += dt - frame[1]
        self.calls[key] += 1
        if not any(f[0] == name for f in self._stack):  # the outermost call of this stage
            self.inclusive[key] += dt
        if self._stack:
            self._stack[-1][1] += dt
        if mark.context is not None:
            self._contexts.pop()
            if self.on_context_end is not None:
                self.on_context_end(mark.context, dt)

    def table(self, context: str) -> dict[str, dict]:
        """``{stage: {"seconds": exclusive, "calls": n, "inclusive_seconds": with callees}}`` of one context."""
        return {name: {"seconds": t, "calls": self.calls[(ctx, name)], "inclusive_seconds": self.inclusive[(ctx, name)]}
                for (ctx, name), t in self.self_time.items() if ctx == context}


class stage:
    """Mark a stage: a decorator of functions and methods, or a context manager around a block.

    name: the stage's name; context: file this stage and what it calls under this context;
    under: ``{enclosing stage: name}``, the name to use when called directly inside that stage
    (e.g. the same product is ``lifting`` when the step calls it, ``hessian_products`` in a solver).
    """

    __slots__ = ("name", "context", "under", "_frames")

    def __init__(self, name: str, *, context: str | None = None, under: dict[str, str] | None = None):
        self.name = name
        self.context = context
        self.under = under
        self._frames: list = []

    def __call__(self, fn: Callable) -> Callable:
        mark = self

        @functools.wraps(fn)
        def marked(*args, **kwargs):
            rec = _active
            if rec is None:
                return fn(*args, **kwargs)
            frame = rec.enter(mark)
            try:
                return fn(*args, **kwargs)
            finally:
                rec.exit(frame)

        return marked

    def __enter__(self) -> "stage":
        rec = _active
        if rec is not None:
            self._frames.append((rec, rec.enter(self)))
        return self

    def __exit__(self, *exc) -> None:
        if self._frames:
            rec, frame = self._frames.pop()
            rec.exit(frame)


class recording:
    """Install ``recorder`` for a block (the one installed before comes back after it)."""

    def __init__(self, recorder: Recorder):
        self.recorder = recorder
        self._saved: list = []

    def __enter__(self) -> Recorder:
        global _active
        self._saved.append(_active)
        _active = self.recorder
        return self.recorder

    def __exit__(self, *exc) -> None:
        global _active
        _active = self._saved.pop()


def active() -> Recorder | None:
    """The installed recorder, or None."""
    return _active
