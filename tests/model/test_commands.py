"""PWM commands: validation of duty, on-time, period and actuator."""

from __future__ import annotations

import math

import pytest

from cvt_sim.model import Actuator, PwmCommand


def test_duty_and_on_time() -> None:
    c = PwmCommand.from_duty(Actuator.CLUTCH, 0.006, 0.05, 600.0)
    assert c.on_time == pytest.approx(0.0003) and c.duty == pytest.approx(0.006)
    assert c.period_ns == 50_000_000


@pytest.mark.parametrize("duty", [-0.01, 1.01, math.nan, math.inf])
def test_duty_outside_unit_interval(duty: float) -> None:
    with pytest.raises(ValueError, match=r"duty = .* is out of range: allowed \[0, 1\]"):
        PwmCommand.from_duty(Actuator.CLUTCH, duty, 0.05)


@pytest.mark.parametrize("period", [0.0, -0.05, math.nan])
def test_period_must_be_positive(period: float) -> None:
    with pytest.raises(ValueError, match=r"pwm_period = .* is out of range"):
        PwmCommand(Actuator.CLUTCH, 0.0, period)


def test_on_time_beyond_period_and_unknown_actuator() -> None:
    with pytest.raises(ValueError, match=r"on_time = 0.06 is out of range: allowed \[0, period = 0.05\]"):
        PwmCommand(Actuator.CLUTCH, 0.06, 0.05)
    with pytest.raises(ValueError, match="actuator = 7 is not allowed"):
        PwmCommand(7, 0.0, 0.05)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="torque_reference"):
        PwmCommand(Actuator.BRAKE, 0.0, 0.05, math.nan)


def test_command_gate_refuses_each_kind_of_bad_stamp_and_names_it() -> None:
    from cvt_sim.model.faults import CommandGate
    from cvt_sim.model.refusal import RefusalKind

    g = CommandGate()  # real time: 1 s ahead at most, 2 periods old at most
    assert g.check(0.0, 5.0, 0.05) is None  # unstamped
    assert g.check(4.96, 5.0, 0.05) is None

    def refused(issued: float, now: float) -> tuple[RefusalKind, str]:
        r = g.check(issued, now, 0.05)
        assert r is not None and r.field == "header.stamp" and r.value == issued
        return r.kind, str(r)

    assert refused(6.5, 5.0)[0] is RefusalKind.AHEAD and "ahead" in refused(6.5, 5.0)[1]
    assert refused(4.8, 5.0)[0] is RefusalKind.STALE and "stale" in refused(4.8, 5.0)[1]
    kind, text = refused(4.95, 5.0)  # older than the 4.96 passed
    assert kind is RefusalKind.ORDER and "out of order" in text
    # Just after a reset: a command computed for the run before it (stamp before the
    # new time origin) is refused, though it is well within two periods.
    g.reset()
    kind, text = refused(-0.004, 0.01)
    assert kind is RefusalKind.ORIGIN and "time origin" in text and ">= 0 s" in text
    assert g.check(0.006, 0.01, 0.05) is None
    assert "finite" in str(g.check(math.nan, 0.01, 0.05))


def test_a_bad_command_field_is_a_refusal_that_names_it() -> None:
    from cvt_sim.model.refusal import Refusal, RefusalKind

    with pytest.raises(Refusal) as info:
        PwmCommand(Actuator.CLUTCH, 0.06, 0.05)
    assert info.value.kind is RefusalKind.VALUE and info.value.field == "on_time" and info.value.value == 0.06
    assert info.value.key == "value:on_time" and "allowed [0, period = 0.05] [s]" in str(info.value)
    with pytest.raises(Refusal) as info:
        PwmCommand(Actuator.CLUTCH, 0.0, -1.0)
    assert info.value.field == "period" and "(0.0, 10.0]" in info.value.allowed
    with pytest.raises(Refusal) as info:
        PwmCommand(7, 0.0, 0.05)  # type: ignore[arg-type]
    assert info.value.field == "actuator" and "2 (brake)" in info.value.allowed


def test_joint_commands_map_duties_to_pwm_commands() -> None:
    from cvt_sim.model.commands import command_from_joints

    c = command_from_joints(["clutch"], [0.006], 0.05)
    assert (c.actuator, c.on_time, c.period) == (Actuator.CLUTCH, pytest.approx(0.0003), 0.05)
    c = command_from_joints(["pwm_period", "brake", "clutch"], [0.02, 0.5, 0.0], 0.05)
    assert (c.actuator, c.on_time, c.period) == (Actuator.BRAKE, pytest.approx(0.01), 0.02)
    c = command_from_joints(["clutch", "brake"], [0.0, 0.0], 0.05)
    assert c.actuator is Actuator.NONE and c.on_time == 0.0


@pytest.mark.parametrize(("names", "positions", "field", "words"), [
    (["clutch"], [1.5], "position[clutch]", "[0, 1]"),
    (["brake"], [float("nan")], "position[brake]", "[0, 1]"),
    (["clutch", "brake"], [0.1, 0.2], "position", "one switch at a time"),
    (["gearbox"], [0.1], "name", "clutch, brake, pwm_period"),
    (["clutch", "clutch"], [0.1, 0.1], "name", "twice"),
    (["clutch"], [], "position", "one per name"),
    (["clutch", "pwm_period"], [0.1, -1.0], "position[pwm_period]", "allowed"),
])
def test_bad_joint_commands_are_refused_naming_the_field(names: list[str], positions: list[float], field: str,
                                                         words: str) -> None:
    from cvt_sim.model.commands import command_from_joints
    from cvt_sim.model.refusal import Refusal

    with pytest.raises(Refusal) as err:
        command_from_joints(names, positions, 0.05)
    assert err.value.field == field and words in str(err.value), str(err.value)
