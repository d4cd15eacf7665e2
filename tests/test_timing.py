"""Stage marks and the recorder: what they attribute and count, exactly; times only as sums of their parts."""
import pytest

from smem_core import timing
from smem_core.timing import Recorder, recording, stage


class FakeClock:
    """A perf_counter that advances by the seconds a fake workload says it took."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def work(self, seconds: float) -> None:
        self.now += seconds


@pytest.fixture
def clock(monkeypatch):
    c = FakeClock()
    monkeypatch.setattr(timing.time, "perf_counter", c)
    return c


def workload(clock):
    """outer (context "step") calls inner twice and a block; inner calls leaf: times in seconds."""

    @stage("leaf")
    def leaf():
        clock.work(0.5)

    @stage("inner")
    def inner():
        clock.work(1.0)
        leaf()

    @stage("outer", context="step")
    def outer():
        clock.work(2.0)
        inner()
        inner()
        with stage("block"):
            clock.work(0.25)

    return outer, inner


def test_nested_stages_record_exclusive_and_inclusive_seconds_and_exact_call_counts(clock):
    outer, inner = workload(clock)
    ended = []
    rec = Recorder(on_context_end=lambda ctx, s: ended.append((ctx, s)))
    with recording(rec):
        for _ in range(3):
            outer()
        inner()  # outside the step context
    step = rec.table("step")
    # per outer call: 2 s own, 2 x (1 s inner + 0.5 s leaf), 0.25 s block
    assert {k: v["calls"] for k, v in step.items()} == {"outer": 3, "inner": 6, "leaf": 6, "block": 3}
    assert {k: v["seconds"] for k, v in step.items()} == pytest.approx(
        {"outer": 6.0, "inner": 6.0, "leaf": 3.0, "block": 0.75})
    assert {k: v["inclusive_seconds"] for k, v in step.items()} == pytest.approx(
        {"outer": 3 * 5.25, "inner": 9.0, "leaf": 3.0, "block": 0.75})
    assert ended == [("step", pytest.approx(5.25))] * 3
    other = rec.table("other")
    assert other == {"inner": {"seconds": pytest.approx(1.0), "calls": 1, "inclusive_seconds": pytest.approx(1.5)},
                     "leaf": {"seconds": pytest.approx(0.5), "calls": 1, "inclusive_seconds": pytest.approx(0.5)}}


def test_a_recursive_stage_counts_its_inclusive_time_once(clock):
    @stage("r")
    def r(n):
        clock.work(1.0)
        if n:
            r(n - 1)

    rec = Recorder()
    with recording(rec):
        r(3)
    assert rec.table("other") == {"r": {"seconds": pytest.approx(4.0), "calls": 4,
                                        "inclusive_seconds": pytest.approx(4.0)}}


def test_a_stage_is_renamed_directly_under_a_given_stage(clock):
    @stage("product", under={"step": "lifting"})
    def product():
        clock.work(1.0)

    @stage("solver")
    def solver():
        product()

    @stage("step")
    def step():
        product()
        solver()

    rec = Recorder()
    with recording(rec):
        step()
    assert {k: v["calls"] for k, v in rec.table("other").items()} == {"step": 1, "lifting": 1, "solver": 1,
                                                                      "product": 1}


def test_a_stage_that_raises_is_recorded_and_leaves_the_recorder_consistent(clock):
    @stage("fails")
    def fails():
        clock.work(1.0)
        raise ValueError("x")

    rec = Recorder()
    with recording(rec):
        with pytest.raises(ValueError):
            fails()
        with stage("after"):
            clock.work(2.0)
    assert rec.table("other")["fails"]["calls"] == 1 and rec.current is None
    assert rec.table("other")["after"]["inclusive_seconds"] == pytest.approx(2.0)


def test_with_no_recorder_marks_record_nothing_and_read_no_clock(monkeypatch):
    reads = []
    monkeypatch.setattr(timing.time, "perf_counter", lambda: reads.append(1) or 0.0)

    @stage("x", context="step")
    def f(a, b=2):
        return a + b

    rec = Recorder()
    with recording(rec):
        assert f(1) == 3
    assert rec.calls == {("step", "x"): 1} and len(reads) == 2
    assert timing.active() is None
    assert f(1, b=3) == 4
    with stage("y"):
        pass
    assert rec.calls == {("step", "x"): 1} and len(reads) == 2  # no clock read, nothing recorded
    assert f.__name__ == "f"  # the mark keeps the function's name and docstring


def test_recording_restores_the_recorder_installed_before():
    a, b = Recorder(), Recorder()
    with recording(a):
        with recording(b):
            assert timing.active() is b
        assert timing.active() is a
    assert timing.active() is None
