"""Setpoints sit on simulated time by publish time, so a recorder that ran behind does not move them.

The recording is the fixture bag (a real lockstep run: 600 then 100 N*m).
A copy gets the receive times of a recorder that fell behind on the sample
streams (up to 2 s by the end) while the small setpoint topic still came in
at once, as on the slow machine where `torque.png` drew the steps early.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from cvt_sim.bag import BagWriter
from cvt_sim.bag.run import load_run

OLD = Path(__file__).resolve().parents[1] / "fixtures" / "bag_2026_12_14"
STREAMS = {"/cvt/state", "/cvt/joint_states", "/cvt/spring_torque", "/clock", "/cvt/cycle"}


def _behind(tmp: Path, lag_s: float) -> Path:
    """The fixture with each stream message received up to ``lag_s`` [s] after it was published."""
    out = tmp / "behind"
    w = BagWriter(out, compression="none")
    w.start()
    with next(OLD.glob("*.mcap")).open("rb") as f:
        reader = make_reader(f)
        messages = list(reader.iter_messages())
    stream_times = [m.publish_time for _, ch, m in messages if ch.topic in STREAMS]
    first, span = min(stream_times), max(stream_times) - min(stream_times)
    for schema, channel, m in messages:
        if channel.topic not in w.stats.topics:
            w.add_topic(channel.topic, schema.name, definition=schema.data.decode())
        late = round(lag_s * 1e9 * max(m.publish_time - first, 0) / span) if channel.topic in STREAMS else 1_000_000
        w.write(channel.topic, m.data, m.publish_time + late, m.publish_time, m.sequence)
    w.finish()
    return out


def test_setpoints_are_placed_by_publish_time_whatever_the_recorder_lag(tmp_path: Path) -> None:
    on_time = load_run(OLD)
    behind = load_run(_behind(tmp_path, 2.0))
    assert (behind.state_log - behind.state_pub).max() > 1.9  # the copy really lags
    assert np.array_equal(behind.setpoint_t, on_time.setpoint_t)
    # The step to 100 N*m lies in the period whose first sample the controller answered
    # with it: the first command of 100 N*m runs one period later.
    step = behind.setpoint_t[np.nonzero(np.diff(behind.setpoint))[0][0] + 1]
    first = next(c for c in behind.cycles if c.torque_reference == 100.0)
    assert first.period_start - 2 * first.period < step <= first.period_start
    # By receive times (what the analysis did before) the step lands far too early.
    sp_log = np.array([t for t, _ in _setpoint_logs(tmp_path / "behind")]) / 1e9
    by_log = np.interp(sp_log, behind.state_log, behind.state_t)
    assert by_log[np.nonzero(np.diff(behind.setpoint))[0][0] + 1] < step - 0.2


def _setpoint_logs(bag: Path) -> list[tuple[int, bytes]]:
    with next(bag.glob("*.mcap")).open("rb") as f:
        return [(m.log_time, m.data) for _, ch, m in make_reader(f).iter_messages()
                if ch.topic == "/cvt/torque_setpoint"]
