"""The paper's tables, computed (not copied): Table 2 within 0.05 %, Table 3's grid optimum."""

from __future__ import annotations

import itertools

import numpy as np

from cvt_sim.model.paper import PAPER_TABLE2, PAPER_TABLE3, hysteresis_run, table2, table3


def test_table2_within_0_05_percent() -> None:
    rows = table2()
    assert [r.on_percent for r in rows] == [x for x, _ in PAPER_TABLE2]
    for r in rows:
        assert abs(r.rel_diff) < 5e-4, (r.on_percent, r.error_norm, r.paper)


def test_table3_switch_times_on_grid_and_norms_within_4_percent() -> None:
    rows = table3()
    assert [r.zeta for r in rows] == [z for z, _, _ in PAPER_TABLE3]
    for r in rows:
        assert r.ts_percent == r.paper_ts_percent, (r.zeta, r.ts_percent)
        assert abs(r.rel_diff) < 0.04, (r.zeta, r.error_norm, r.paper_error_norm)
        # The continuous optimum is at least as good as the grid's and lies next to it.
        assert r.continuous_error_norm <= r.error_norm + 1e-12
        assert abs(r.continuous_ts_percent - r.ts_percent) <= 0.0125
    # The paper's conclusion: the optimum falls steadily as the damping ratio falls.
    cont = [r.continuous_ts_percent for r in rows]
    assert all(a < b for a, b in itertools.pairwise(cont))


def test_hysteresis_run_switches_off_at_one_percent_over() -> None:
    samples, on_times = hysteresis_run(periods=10)
    assert len(on_times) == 10
    # First pulse: just under Table 2's 0.6 % (611 N*m there, 606 N*m is the threshold).
    assert 0.0029 < on_times[0] / 0.05 * 100 * 0.005 < 0.003 or 0.59 < on_times[0] / 0.05 * 100 < 0.6
    assert np.all(np.isfinite(samples.spring_torque))
    assert samples.spring_torque.max() <= 606.0 + 1e-6 + 1e-3  # never far beyond the threshold
