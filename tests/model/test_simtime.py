"""Pause, step and run-until as the lockstep plant asks them, period by period."""

from __future__ import annotations

import math

from cvt_sim.simtime import SimCommand, SimControl, SimState


def _run(c: SimControl, starts: list[float]) -> list[float]:
    """The period starts that may run, stopping at the first that may not."""
    out = []
    for t in starts:
        if not c.may_start(t):
            break
        out.append(t)
    return out


def test_step_runs_that_many_periods_then_pauses() -> None:
    c = SimControl()
    assert c.command(SimCommand.PAUSE, 0, 0.0, 1.0)[0] and not c.may_start(1.0)
    assert c.command(SimCommand.STEP, 3, 0.0, 1.0)[0]
    assert _run(c, [1.0, 1.05, 1.1, 1.15, 1.2]) == [1.0, 1.05, 1.1]
    assert c.state is SimState.PAUSED and not c.may_start(1.15)


def test_run_until_stops_at_the_first_boundary_at_or_past_the_time() -> None:
    c = SimControl()
    assert c.command(SimCommand.RUN_UNTIL, 0, 0.12, 0.0)[0]
    assert _run(c, [0.0, 0.05, 0.10, 0.15]) == [0.0, 0.05, 0.10]
    assert c.state is SimState.PAUSED
    assert c.command(SimCommand.RUN, 0, 0.0, 0.15)[0] and c.may_start(0.15) and c.until == math.inf


def test_bad_requests_are_refused_naming_the_field() -> None:
    c = SimControl()
    ok, text = c.command(SimCommand.STEP, 0, 0.0, 0.0)
    assert not ok and text.startswith("periods = 0")
    ok, text = c.command(SimCommand.RUN_UNTIL, 0, float("nan"), 1.0)
    assert not ok and text.startswith("time = nan")
    ok, text = c.command(SimCommand.RUN_UNTIL, 0, 0.5, 1.0)
    assert not ok and "after 1.000000 s" in text
    ok, text = c.command(9, 0, 0.0, 0.0)
    assert not ok and text.startswith("command = 9")
    assert c.state is SimState.RUNNING  # nothing refused changed it
