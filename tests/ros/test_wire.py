"""The plant's CDR layouts against rclpy's own serialization and an independent reader (rosbags)."""

from __future__ import annotations

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from cvt_sim.model import Actuator, Parameters, Plant, PwmCommand  # noqa: E402
from cvt_sim.model.engine import run_period  # noqa: E402
from cvt_sim.model.faults import Faults, FaultSettings  # noqa: E402
from cvt_sim.wire.convert import JOINTS, Wire, state_sample  # noqa: E402
from cvt_sim_interfaces.msg import CycleReport, PlantState  # noqa: E402


@pytest.fixture(scope="module")
def period() -> tuple[Wire, object, object]:
    wire = Wire()
    p = Parameters().replace(load_torque=100.0)
    run = run_period(Plant(p), 1_000_000, PwmCommand(Actuator.CLUTCH, 3e-4, 0.05, 600.0))
    return wire, run, wire.encode_period(run, 1_797_000_000_123_456_789, Faults(FaultSettings()), p,
                                         with_clock=True)


def test_every_sample_message_reads_back_with_rclpy(period: tuple) -> None:
    wire, run, m = period
    for i in (0, 1, 17, len(run) - 1):
        js = deserialize_message(m.joint_states[i], JointState)
        x = run.samples.state[i]
        assert list(js.name) == list(JOINTS)
        assert list(js.position) == [x[0], x[4], x[1]] and js.velocity[0] == x[2] and js.velocity[2] == x[3]
        assert js.effort[1] == run.samples.spring_torque[i]
        stamp = 1_797_000_000_123_456_789 + int(run.times_ns[i])
        assert js.header.stamp.sec * 10**9 + js.header.stamp.nanosec == stamp
        live = (True, 2, 3, 4, 5, 6, 7, False, 1000.0, PlantState.SIM_STEPPING, 3)
        st = deserialize_message(wire.finish_state(m.state[i], *live), PlantState)
        assert (st.period_index, st.mode, st.flywheel_angle, st.energy_residual) == (
            0, int(run.samples.mode[i]), x[0], run.residual[i])
        assert (st.watchdog_active, st.watchdog_trips, st.dropped_commands, st.foreign_commands, st.publish_rate,
                st.sim_state, st.lifecycle_state) == (True, 2, 6, 7, 1000.0, PlantState.SIM_STEPPING, 3)
        clock = deserialize_message(m.clock[i], Clock)
        assert clock.clock.sec * 10**9 + clock.clock.nanosec == stamp
    cr = deserialize_message(m.cycle, CycleReport)
    assert cr.period_index == 0 and cr.tracking_error == run.report.tracking_error and cr.actuator == 1


def test_layouts_match_rclpys_serialization_but_for_its_padding(period: tuple) -> None:
    wire, _run, m = period
    for ours, kind in ((wire.finish_state(m.state[3], *([0] * len(wire.live_fields))), PlantState),
                       (m.joint_states[3], JointState), (m.cycle, CycleReport), (m.clock[3], Clock)):
        theirs = bytes(serialize_message(deserialize_message(ours, kind)))
        # rclpy's serializer (Fast DDS) leaves padding bytes uninitialised and may append some.
        assert len(theirs) >= len(ours)
        assert deserialize_message(theirs[:len(ours)], kind) == deserialize_message(ours, kind)
    ours = wire.finish_state(m.state[3], *([0] * len(wire.live_fields)))
    # Padding: the bytes between fields are zero (PlantState: after the 1-byte mode, before period_index).
    off = wire.plant_state.offset("period_index")
    assert ours[wire.plant_state.offset("mode") + 1:off] == b"\x00" * (off - wire.plant_state.offset("mode") - 1)


def test_rosbags_reads_our_bytes(period: tuple) -> None:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from cvt_sim.wire.msgdefs import msg_text

    wire, run, m = period
    store = get_typestore(Stores.ROS2_KILTED)
    store.register(get_types_from_msg(msg_text("cvt_sim_interfaces/msg/PlantState"),
                                      "cvt_sim_interfaces/msg/PlantState"))
    # rosbags refuses a message whose size does not match its CDR ("size mismatch").
    st = store.deserialize_cdr(wire.finish_state(m.state[5], *([0] * len(wire.live_fields))),
                               "cvt_sim_interfaces/msg/PlantState")
    assert st.flywheel_speed == run.samples.state[5][2]
    js = store.deserialize_cdr(m.joint_states[5], "sensor_msgs/msg/JointState")
    assert list(js.position) == [run.samples.state[5][0], run.samples.state[5][4], run.samples.state[5][1]]


def test_a_reader_takes_fields_from_the_bytes(period: tuple) -> None:
    wire, run, m = period
    rec = wire.state_record(wire.finish_state(m.state[9], *([0] * len(wire.live_fields))))
    assert rec is not None
    s = state_sample(rec)
    assert s.period_index == 0 and s.time == pytest.approx(0.009) and np.array_equal(s.state, run.samples.state[9])
    assert wire.state_record(b"\x00\x01\x00\x00" + b"\x00" * 10) is None  # not this layout: None, not garbage


def test_the_state_head_is_the_sample_fields(period: tuple) -> None:
    """What the controller screens a state on equals what it would decode in full."""
    wire, _, m = period
    for head in m.state:
        data = wire.finish_state(head, *([0] * len(wire.live_fields)))
        s = state_sample(deserialize_message(data, PlantState))
        stamp, k, start, t_in = wire.state_head(data)
        assert (stamp, k, start, t_in) == (s.stamp_ns, s.period_index, s.period_start, s.time_in_period)
        assert start + t_in == s.time
    assert wire.state_head(b"\x00\x01\x00\x00" + b"\x00" * 10) is None
    assert wire.state_head(b"\x00\x00\x00\x00" + data[4:]) is None  # big endian: not this layout
    with pytest.raises(ValueError, match="wire order"):
        wire.plant_state.picker("period_index", "header.stamp.sec")


def test_a_state_padded_as_a_fast_dds_reader_receives_it_reads_back(period: tuple) -> None:
    """Fast DDS pads every payload to a multiple of 4 bytes; other sizes are another message version."""
    wire, _run, m = period
    data = wire.finish_state(m.state[3], *([0] * len(wire.live_fields)))
    padded = data + bytes(-len(data) % 4)
    assert wire.state_record(padded) is not None and wire.state_head(padded) == wire.state_head(data)
    assert wire.state_record(padded + bytes(4)) is None and wire.state_record(data[:-4]) is None


def test_plant_state_names_every_mode_with_the_cores_number() -> None:
    from cvt_sim.model import Mode

    assert {m.name: int(m) for m in Mode} == {name[len("MODE_"):]: getattr(PlantState, name)
                                              for name in dir(PlantState) if name.startswith("MODE_")}


def test_the_plants_live_counters_fill_the_states_live_fields(period: tuple) -> None:
    """Counters.live() gives the live fields in the wire's order, whatever their number."""
    from cvt_sim.nodes.plant import Counters

    wire, _run, m = period
    c = Counters(names=wire.live_fields, watchdog_active=True, watchdog_trips=2, overruns=7, late_commands=1,
                 refused_commands=3, dropped_commands=4, foreign_commands=5, overloaded=True,
                 publish_rate=500.0, sim_state=PlantState.SIM_STEPPING, lifecycle_state=3)
    msg = deserialize_message(wire.finish_state(m.state[2], *c.live()), PlantState)
    assert [getattr(msg, n) for n in wire.live_fields] == [getattr(c, n) for n in wire.live_fields]
    assert msg.overruns == 7 and msg.watchdog_active and msg.publish_rate == 500.0
    c.overruns = 8  # read at each call, not kept from the first
    assert c.live()[list(wire.live_fields).index("overruns")] == 8
    assert Counters(names=("overruns",), overruns=9).live() == (9,)
    assert Counters().live() == ()
