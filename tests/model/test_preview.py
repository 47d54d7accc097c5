"""Merging previews on one grid: the past kept, the newest winning, restarts not merged."""

from __future__ import annotations

import numpy as np
import pytest

from cvt_sim.model.preview import Preview

DT = 0.005
MS = 1_000_000


def grid(first: int, n: int, f: object = None) -> Preview:
    """Points first..first+n-1 of the grid, value = 10 * index (so each point says where it is)."""
    idx = np.arange(first, first + n)
    return Preview(first * 5 * MS, DT, 10.0 * idx if f is None else np.asarray(f, dtype=float))


def test_merged_times_are_the_same_floats_whatever_arrived() -> None:
    """The grid origin is kept: the same point has bit for bit the same time however it was reached."""
    direct = grid(0, 300)
    stepped = grid(0, 100)
    for first in (7, 19, 60, 61, 150, 200):
        # a stamp a nanosecond off, as integer stamps of float times are
        stepped = stepped.merged(Preview(first * 5 * MS + (first % 2), DT, 10.0 * np.arange(first, first + 100)),
                                 keep=10.0)
    assert stepped.first == 0 and stepped.origin_ns == 0
    assert np.array_equal(stepped.times(123), direct.times(123))
    assert all(stepped.at(t, 0) == direct.at(t, 0) for t in np.linspace(0.0, 1.4, 977))


def test_newer_is_extended_back_with_the_older_points() -> None:
    m = grid(0, 100).merged(grid(40, 100), keep=1.0)
    t0, t1 = m.span(0)
    assert t0 == pytest.approx(0.0) and t1 == pytest.approx(139 * DT)
    # Every point is where it belongs: the older ones before 40, the newer ones from it.
    np.testing.assert_allclose(m.torque, 10.0 * np.arange(140))
    assert m.at(0.1, 0) == pytest.approx(200.0)  # index 20, only in the older one


def test_keep_bounds_the_history() -> None:
    m = grid(0, 100).merged(grid(40, 100), keep=10 * DT)
    assert m.span(0)[0] == pytest.approx(30 * DT)
    np.testing.assert_allclose(m.torque, 10.0 * np.arange(30, 140))


def test_newer_wins_where_they_overlap() -> None:
    m = grid(0, 100).merged(grid(40, 10, np.full(10, -1.0)), keep=1.0)
    np.testing.assert_allclose(m.torque[40:], -1.0)
    assert m.torque.size == 50


@pytest.mark.parametrize("newer", [
    Preview(0, DT, np.ones(5)),  # starts earlier: the source restarted
    Preview(40 * 5 * MS + 2 * MS, DT, np.ones(5)),  # off the grid
    Preview(40 * 5 * MS, 2 * DT, np.ones(5)),  # another interval
    Preview(200 * 5 * MS, DT, np.ones(5)),  # a gap after the older one's end
])
def test_what_is_not_on_the_same_grid_replaces(newer: Preview) -> None:
    older = grid(10, 100)
    assert older.merged(newer, keep=1.0) is newer


def test_epoch_shifts_times_and_ends_hold() -> None:
    p = grid(0, 3)  # 0, 10, 20 at 0, 5, 10 ms
    assert p.at(0.0075, 1000 * MS) == pytest.approx(20.0)  # its points at -1.0 s on: past the end
    assert p.at(-1.0, 0) == pytest.approx(0.0)
    assert p.at(0.0025, 0) == pytest.approx(5.0)


@pytest.mark.parametrize("interval, torque", [(0.0, [1.0]), (float("nan"), [1.0]), (DT, []), (DT, [np.inf])])
def test_bad_previews_are_refused(interval: float, torque: list[float]) -> None:
    with pytest.raises(ValueError, match=r"interval|torque"):
        Preview(0, interval, np.asarray(torque, dtype=float))
