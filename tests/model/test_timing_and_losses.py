"""The overload monitor's verdicts and the recorder's loss count, without ROS or a clock."""

from __future__ import annotations

import pytest

from cvt_sim.bag.losses import SequenceTracker
from cvt_sim.timing import MAX_LAG, WINDOW, OverloadMonitor, Verdict, degraded_stride


def _feed(mon: OverloadMonitor, lags: list[float], wall0: float, dt: float, cpu_per: float) -> list[Verdict]:
    out = []
    for i, lag in enumerate(lags):
        v = mon.sample(lag, wall0 + i * dt, lambda i=i: (i + 1) * cpu_per)
        if v is not None:
            out.append(v)
    return out


def test_a_plant_that_keeps_up_is_not_overloaded() -> None:
    mon = OverloadMonitor(1e-3)
    mon.restart(0.0, 0.0)
    verdicts = _feed(mon, [5e-5] * 3000, 0.0, 1e-3, 2e-5)
    assert len(verdicts) >= 4 and not any(v.overloaded for v in verdicts)


def test_a_growing_backlog_is_overload_within_a_window_and_says_what_it_costs() -> None:
    mon = OverloadMonitor(1e-3)
    mon.restart(0.0, 0.0)
    # Publishing 1.6 ms per 1 ms sample: the lag grows by 0.6 ms a sample.
    lags = [0.0006 * i for i in range(2000)]
    verdicts = _feed(mon, lags, 0.0, 1.6e-3, 1.5e-3)
    first = next(v for v in verdicts if v.overloaded)
    assert first.samples * 1.6e-3 <= 2 * WINDOW
    assert first.held_rate == pytest.approx(625.0, rel=0.02)
    assert first.cost_per_sample == pytest.approx(1.5e-3, rel=0.02)


def test_a_recovering_backlog_is_not_overload_but_a_large_one_is() -> None:
    mon = OverloadMonitor(1e-3)
    mon.restart(0.0, 0.0)
    shrinking = [0.2 - 0.0002 * i for i in range(900)]  # late, but catching up
    assert not any(v.overloaded for v in _feed(mon, shrinking, 0.0, 1e-3, 1e-5))
    mon.restart(0.0, 0.0)
    stuck = [MAX_LAG + 0.1 - 0.00001 * i for i in range(900)]  # shrinking, but seconds behind
    assert any(v.overloaded for v in _feed(mon, stuck, 0.0, 1e-3, 1e-5))


def test_degrading_picks_a_rate_with_headroom_on_the_same_grid() -> None:
    assert degraded_stride(50_000.0, 9_000.0, 1) == 12  # 50 kHz / 12 = 4.2 kHz <= half of 9 kHz
    assert degraded_stride(1000.0, 990.0, 1) == 3       # always at least the next multiple
    assert degraded_stride(1000.0, 10.0, 4) == 200


def test_losses_are_counted_per_writer_from_sequence_numbers() -> None:
    t = SequenceTracker()
    assert t.observe("/a", b"w1", 7) == 0          # first seen: a recorder that joined late lost nothing
    assert t.observe("/a", b"w1", 8) == 0
    assert t.observe("/a", b"w1", 11) == 2         # 9 and 10 never came
    assert t.observe("/a", b"w2", 1) == 0          # another writer on the topic: its own numbers
    assert t.observe("/a", b"w2", 2) == 0
    assert t.observe("/a", b"w1", 10) == 0         # a late resend is not a loss, nor undoes one
    assert t.observe("/b", b"w1", None) == 0       # a middleware that does not say
    assert t.lost("/a") == 2 and t.lost("/b") == 0 and t.total == 2 and t.topics["/a"].gaps == 1
