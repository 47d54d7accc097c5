"""Bags written by an older version stay readable: the analysis reads the fields a bag has."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from cvt_sim.bag.analyze import analyze
from cvt_sim.bag.resimulate import resimulate
from cvt_sim.bag.run import load_run

OLD = Path(__file__).resolve().parents[1] / "fixtures" / "bag_2026_12_14"


def test_an_older_bag_is_analyzed_with_the_fields_it_has(tmp_path: Path) -> None:
    run = load_run(OLD)
    assert set(run.missing) == {"overloaded", "publish_rate"}  # added since that version
    assert run.has("overruns") and run.state_t.size == run.counts["/cvt/state"] > 100
    r = analyze(OLD, tmp_path)
    assert r["missing_fields"] == ["overloaded", "publish_rate"]
    assert "overloaded_samples" not in r["timing"] and r["timing"]["overruns"] == 0
    assert [p["setpoint"] for p in r["phases"][1:]] == [600.0, 100.0]  # period 0 runs no command
    assert abs(r["energy_balance"]["relative_residual"]) < 1e-12
    assert r["losses"] == {"counted": False}  # that recorder did not count them
    assert all(Path(p).stat().st_size > 0 for p in r["plots"])


def test_an_older_lockstep_bag_resimulates_to_rounding() -> None:
    c = resimulate(OLD)
    assert c.clock_mode == "lockstep" and c.periods >= 15 and c.samples > 100
    # That version stepped sample by sample, this one a period at a time: the same to rounding.
    assert all(d < 1e-9 for d in c.max_abs_deviation.values()), c.max_abs_deviation
    assert np.isfinite(list(c.max_abs_deviation.values())).all()
