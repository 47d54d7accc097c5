"""The diagnostic levels: the worst rule raised, with every reason of that level."""

from __future__ import annotations

from cvt_sim.health import THRESHOLDS, Deltas, Level, judge


def test_levels_follow_the_thresholds() -> None:
    assert judge("plant", {"overrun_share": 0.0}, {}).level is Level.OK
    s = judge("plant", {"overrun_share": 0.02, "watchdog_active": 1.0}, {"overruns": 3})
    assert s.level is Level.WARN and "watchdog" in s.message and "1 %" in s.message
    assert s.values["overruns"] == "3"
    assert judge("plant", {"overloaded": 1.0, "watchdog_active": 1.0}, {}).message.startswith("cannot hold")
    assert judge("controller", {"solve_share_max": 0.6}, {}).level is Level.WARN
    assert judge("controller", {"solve_share_max": 1.2}, {}).level is Level.ERROR
    assert judge("controller", {"guard_share": 0.4}, {}).level is Level.OK
    assert "guard" in judge("controller", {"guard_share": 0.9}, {}).message
    assert judge("recorder", {"disk_free_mb": 500.0}, {}).level is Level.WARN
    assert judge("recorder", {"disk_free_mb": 50.0}, {}).level is Level.ERROR
    assert judge("recorder", {"disk_free_mb": 5e4}, {}).level is Level.OK


def test_every_rule_names_a_node_and_raises_a_level() -> None:
    assert {r.node for r in THRESHOLDS} == {"plant", "controller", "recorder"}
    assert all(r.level in (Level.WARN, Level.ERROR) and r.text for r in THRESHOLDS)


def test_deltas_count_growth_since_the_last_report() -> None:
    d = Deltas()
    assert d.new("x", 5) == 0  # the first report has nothing to compare with
    assert d.new("x", 8) == 3
    assert d.new("x", 8) == 0
    started = Deltas(x=2)
    assert started.new("x", 5) == 3  # from the start given
    zeroed = Deltas(default=0.0, x=2)
    assert zeroed.new("y", 4) == 4 and zeroed.new("x", 5) == 3  # every other name from the default


def test_the_reliability_page_lists_every_threshold() -> None:
    from pathlib import Path

    page = (Path(__file__).resolve().parents[2] / "docs" / "reliability.md").read_text()
    for r in THRESHOLDS:
        row = f"| {r.node} | `{r.figure}` | {r.level.name} | {'<' if r.below else '>'} {r.bound:g}: {r.text} |"
        assert row in page, row
