"""Recording, replay and resimulation with the real executables.

The module records one 60 s real-time run at 1 kHz (plant, controller,
recorder as processes; a probe node here holds the setpoint and keeps what
it received), then checks the bag with an independent reader (rosbags),
our analyzer, replay and resimulation. Two shorter runs check a hard kill
of the recorder and a lockstep recording.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from mcap.reader import make_reader  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402
from nodes_harness import Nodes, Probe, exe, over_udp  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

from cvt_sim.nodes.base import take_queued  # noqa: E402
from cvt_sim.nodes.qos import STREAM_QOS  # noqa: E402
from cvt_sim.wire.convert import stamp_ns  # noqa: E402
from cvt_sim_interfaces.msg import PlantState  # noqa: E402

SECONDS = 60.0
STATE_FIELDS = ("mode", "period_index", "time_in_period", "flywheel_angle", "spring_input_angle", "output_angle",
                "flywheel_speed", "spring_input_speed", "output_speed", "spring_torque", "damper_torque",
                "energy_residual", "watchdog_trips")


# What the plant logs when this machine cannot hold its sample rate (the whole suite on
# one core of a slow machine, say). Then no recorder can be owed every message: the
# writers' history (1 s) moves on past a starved reader. What holds on any machine is
# the accounting: each message published is in the bag or counted lost, and the recorder
# says so (exit 3). Zero loss at 1 kHz is bench_recorder's target, measured apart; here
# it is asserted whenever the plant held its rate.
OVERLOAD = "overload: this machine cannot hold"
STREAMS = ("/cvt/state", "/cvt/joint_states", "/cvt/spring_torque", "/cvt/cycle")


def published(log: str) -> tuple[int, int]:
    m = re.search(r"published (\d+) samples and (\d+) period reports", log)
    assert m, log[-2000:]
    return int(m.group(1)), int(m.group(2))


def refused(log: str) -> dict[str, int]:
    """Per topic, the messages the plant's writers refused (never sent, so no recorder's loss)."""
    m = re.search(r"(\d+) messages refused by a writer((?:, \S+ \d+)*)\)", log)
    assert m, log[-2000:]
    per_topic = {t: int(n) for t, n in re.findall(r", (\S+) (\d+)", m.group(2))}
    assert sum(per_topic.values()) == int(m.group(1)), m.group(0)
    return per_topic


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([exe("cvt-sim"), *args], capture_output=True, text=True, timeout=300)


def hold(probe: Probe, cond: Any, timeout: float) -> bool:
    """Spin the probe, publishing the 600 N*m setpoint every 50 ms, until cond()."""
    end = time.monotonic() + timeout
    last = 0.0
    while time.monotonic() < end:
        if time.monotonic() - last > 0.05:
            probe.setpoint_pub.publish(Float64(data=600.0))
            last = time.monotonic()
        rclpy.spin_once(probe.node, timeout_sec=0.01)
        if cond():
            return True
    return False


@pytest.fixture(scope="module")
def run60(ros: None, tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    tmp = tmp_path_factory.mktemp("rec60")
    n = Nodes(tmp)
    probe = Probe("probe_recording")
    try:
        n.start("recorder", "-p", f"bag_directory:={tmp}", "-p", "name:=run60")
        n.start("controller")
        assert hold(probe, lambda: probe.setpoint_pub.get_subscription_count() > 0, 20.0)
        # Time 0 once controller, recorder and this probe all read /cvt/state: nothing is missed.
        n.start("plant", "-p", "realtime_min_subscribers:=3")
        assert hold(probe, lambda: len(probe.states) > 1 and
                    stamp_ns(probe.states[-1]) - stamp_ns(probe.states[0]) >= SECONDS * 1e9, SECONDS + 60.0), \
            n.log("plant")[-1000:]
        plant = n.procs.pop("plant")
        os.killpg(plant.pid, signal.SIGINT)
        assert plant.wait(timeout=10) == 0, n.log("plant")[-2000:]
        hold(probe, lambda: False, 1.0)  # what is still on the wire
        recorder = n.procs.pop("recorder")
        os.killpg(recorder.pid, signal.SIGINT)
        rec_code = recorder.wait(timeout=30)
        codes = n.close()
        from cvt_sim.bag.reader import bag_custom_data

        custom = bag_custom_data(tmp / "run60")
        plant_log = n.log("plant")
        data = {"bag": tmp / "run60", "states": list(probe.states), "cycles": list(probe.cycles),
                "published": published(plant_log), "recorder_code": rec_code,
                "recorder_log": n.log("recorder"), "codes": codes, "tmp": tmp,
                "overloaded": OVERLOAD in plant_log,
                "lost": {t: int(custom.get(f"lost_messages.{t}", 0)) for t in STREAMS},
                "lost_total": int(custom.get("lost_messages", -1)),
                "lost_anywhere": sum(int(v) for k, v in custom.items() if k.startswith("lost_messages.")),
                "refused": refused(plant_log)}
    finally:
        n.close()
        # Gone before the module's other tests: a reader of /cvt/state left standing is
        # counted by their plants' realtime_min_subscribers and lockstep_min_subscribers, which
        # then start before the reader they were meant to wait for (a recorder lost period 0).
        probe.close()
    yield data


def test_sigint_leaves_a_complete_bag(run60: dict[str, Any]) -> None:
    lost = run60["lost_total"]
    assert lost == run60["lost_anywhere"], run60["lost"]  # the metadata's total is its topics'
    if not run60["overloaded"]:
        assert lost == 0 and not run60["refused"], \
            f"the plant held its rate, the recorder lost {run60['lost']}, writers refused {run60['refused']}"
    # Complete (0), or messages lost, counted and said (3).
    assert run60["recorder_code"] == (3 if lost else 0), run60["recorder_log"][-2000:]
    assert (f"{lost} messages lost" in run60["recorder_log"]) == bool(lost), run60["recorder_log"][-2000:]
    assert all(c == 0 for c in run60["codes"].values()), run60["codes"]
    bag = run60["bag"]
    assert (bag / "metadata.yaml").is_file() and (bag / "run60_0.mcap").is_file()
    with (bag / "run60_0.mcap").open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == "ros2"
    assert summary is not None and summary.statistics is not None
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    assert all("offered_qos_profiles" in c.metadata for c in summary.channels.values())
    assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    state_schema = next(s for s in summary.schemas.values() if s.name == "cvt_sim_interfaces/msg/PlantState")
    assert b"MSG: std_msgs/Header" in state_schema.data and b"MSG: builtin_interfaces/Time" in state_schema.data
    assert "/cvt/state: " in run60["recorder_log"]  # the per-topic counts, printed at the end


def test_counts_recorded_equal_counts_published(run60: dict[str, Any]) -> None:
    from cvt_sim.bag import bag_counts

    samples, reports = run60["published"]
    assert samples >= SECONDS * 1000
    counts = bag_counts(run60["bag"])
    lost, refused = run60["lost"], run60["refused"]
    # Every message published is in the bag, counted lost by the recorder or refused by the
    # plant's writer (none of either unless the plant overloaded).
    for topic in STREAMS[:3]:
        assert counts[topic] + lost[topic] + refused.get(topic, 0) == samples, (topic, counts, lost, refused)
    assert counts["/cvt/cycle"] + lost["/cvt/cycle"] + refused.get("/cvt/cycle", 0) == reports, (counts, lost)


def test_rosbags_reads_every_message_as_published(run60: dict[str, Any]) -> None:
    # An independent reader; our message types come from the definitions in the file.
    from rosbags.highlevel import AnyReader

    received = {stamp_ns(m): m for m in run60["states"]}
    recorded = {}
    joint = {}
    with AnyReader([run60["bag"]]) as reader:
        conns = [c for c in reader.connections if c.topic in ("/cvt/state", "/cvt/joint_states")]
        for conn, _, raw in reader.messages(connections=conns):
            m = reader.deserialize(raw, conn.msgtype)
            (recorded if conn.topic == "/cvt/state" else joint)[stamp_ns(m)] = m
    # The independent reader finds every sample the plant published (less those counted lost) ...
    samples, lost, refused = run60["published"][0], run60["lost"], run60["refused"]
    for topic, got in (("/cvt/state", recorded), ("/cvt/joint_states", joint)):
        assert len(got) == samples - lost[topic] - refused.get(topic, 0), topic
    # ... and each one this probe received, field for field. The probe is test code in
    # Python: on a loaded core it can fall more than the writer's history (1 s) behind
    # and miss some, so what it must have is a tenth of the run, not all of it.
    common = set(received) & set(recorded)
    not_in_bag = len(received) - len(common)  # received here, counted missing from the bag
    assert not_in_bag <= lost["/cvt/state"] + refused.get("/cvt/state", 0) + 0.01 * len(received)
    assert len(common) >= SECONDS * 1000 * 0.1
    for k in common:
        a, b = received[k], recorded[k]
        assert all(getattr(a, f) == getattr(b, f) for f in STATE_FIELDS), k
        j = joint.get(k)
        if j is None:
            continue  # a joint state counted lost
        assert list(j.name) == ["flywheel", "spring_input", "output"]
        assert list(j.position) == [b.flywheel_angle, b.spring_input_angle, b.output_angle]
        assert list(j.velocity) == [b.flywheel_speed, b.spring_input_speed, b.output_speed]


def test_analyze_reports_the_run(run60: dict[str, Any], tmp_path: Path) -> None:
    r = run_cli("analyze", str(run60["bag"]), "--out", str(tmp_path / "an"), "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    # The 600 N*m hold, one phase, or more where the watchdog released the switches
    # (a starved controller on a loaded machine): those periods form phases of their own.
    trips = (run60["tmp"] / "plant.log").read_text().count("watchdog: no command")
    assert rep["timing"]["watchdog_trips"] == trips
    held = [p for p in rep["phases"] if p["setpoint"] == 600.0]
    assert 1 <= len(held) <= 1 + trips and sum(p["periods"] for p in held) >= 1100, rep["phases"]
    hold_phase = max(held, key=lambda p: p["periods"])
    assert abs(hold_phase["mean_torque_error"]) < 0.05 * 600.0
    # On the 1 ms grid, with a gap where the recorder counted a loss, and nowhere else.
    lost = run60["lost"]["/cvt/state"] + run60["refused"].get("/cvt/state", 0)
    assert rep["timing"]["samples_missing"] == lost and rep["timing"]["stamp_step_min_s"] == pytest.approx(1e-3)
    assert lost or rep["timing"]["stamp_step_max_s"] == pytest.approx(1e-3)
    assert abs(rep["energy_balance"]["relative_residual"]) < 1e-9
    assert rep["message_counts"]["/cvt/state"] == run60["published"][0] - lost
    for name in ("torque.png", "speeds.png", "energies.png", "period_error.png", "samples.csv"):
        assert (tmp_path / "an" / name).stat().st_size > 1000


def test_replay_reproduces_sequence_and_timing(run60: dict[str, Any], nodes: Nodes, ros: None) -> None:
    node = Node("probe_replay")
    raw: list[tuple[float, bytes]] = []
    # When each message was published (its DDS source timestamp, the replay's system
    # clock, as the recorder's log times are): this probe's own wake-ups do not count.
    # Everything queued is taken at each wake-up, raw: one executor round per message
    # fell more than the writer's history behind on a loaded core and missed some.

    def on_state(data: bytes, info: Any) -> None:
        raw.append((info["source_timestamp"] / 1e9, data))
        raw.extend((i["source_timestamp"] / 1e9, d) for d, i in take_queued(sub, None))

    sub = node.create_subscription(PlantState, "/replayed/state", on_state, STREAM_QOS, raw=True)
    try:
        nodes.start("replay", argv=(str(run60["bag"]), "--topics", "/cvt/state", "--remap",
                                    "/cvt/state:=/replayed/state", "--duration", "5", "--wait-for-subscribers", "1"))
        end = time.monotonic() + 30
        while time.monotonic() < end and nodes.procs["replay"].poll() is None:
            rclpy.spin_once(node, timeout_sec=0.01)
        for _ in range(50):
            rclpy.spin_once(node, timeout_sec=0.01)
        assert nodes.procs["replay"].wait(timeout=10) == 0, nodes.log("replay")
    finally:
        node.destroy_node()
    got = [(t, stamp_ns(deserialize_message(d, PlantState))) for t, d in raw]
    from cvt_sim.bag import raw_messages

    rec = [(m.log_time, m) for m in raw_messages(run60["bag"], {"/cvt/state"})]
    first = rec[0][0]
    rec = [(t, m) for t, m in rec if t - first <= 5e9]
    rec_stamps = [stamp_ns(deserialize_message(m.data, PlantState)) for _, m in rec]
    assert [s for _, s in got] == rec_stamps  # the same messages, in the same order
    published = np.array([a for a, _ in got]) - got[0][0]
    logged = (np.array([t for t, _ in rec]) - rec[0][0]) / 1e9
    lag = published - logged
    slope, icept = np.polyfit(logged, lag, 1)
    resid = np.abs(lag - (slope * logged + icept))
    figures = {"slope": slope, "p50": np.percentile(resid, 50), "p99": np.percentile(resid, 99), "max": resid.max()}
    # Replay sleeps to absolute deadlines from its start, so a late wake-up delays that
    # message alone and the lateness does not build up. What holds on any machine: the
    # rate, to 0.5 % (a replay that lost its timing, or ran as fast as it could, fails
    # it), and the messages on time but for the moments the replay was not running (the
    # median within 5 ms of the fit: p99 0.1-0.4 ms on an idle machine, the median 1.2 ms
    # with the suite on one core and a CPU hog on the other). The worst is what the load
    # makes it (a message 44 ms late was seen on that loaded core), so it is bounded loosely.
    assert abs(slope) < 0.005 and figures["p50"] < 0.005, figures
    assert figures["max"] < 0.5, figures  # never seconds behind


def test_resimulating_the_realtime_recording(run60: dict[str, Any]) -> None:
    r = subprocess.run([exe("replay"), str(run60["bag"]), "--resimulate", "--json"], capture_output=True,
                       text=True, timeout=300)
    if run60["lost"]["/cvt/cycle"] or run60["refused"].get("/cvt/cycle"):  # a period's command unknown: refused
        assert r.returncode == 2 and "period reports missing" in r.stderr, r.stderr
        return
    assert r.returncode == 0, r.stderr
    c = json.loads(r.stdout)
    missing = run60["lost"]["/cvt/state"] + run60["refused"].get("/cvt/state", 0)
    assert c["clock_mode"] == "realtime" and c["samples"] >= SECONDS * 1000 - missing
    # Commands act at period boundaries and the reports say which one did: the
    # run is reproduced exactly, whatever the wall-clock timing was.
    assert c["identical"], c["max_abs_deviation"]


def test_hard_kill_leaves_a_readable_bag(nodes: Nodes, probe: Probe, tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    over_udp(monkeypatch)  # it kills a node: see Nodes.kill
    nodes.start("recorder", "-p", f"bag_directory:={tmp_path}", "-p", "name:=killed")
    nodes.start("plant", "-p", "realtime_min_subscribers:=2")  # the recorder and this probe
    assert probe.spin_until(lambda: len(probe.states) >= 3000, 30.0)
    killed_at = time.monotonic()
    arrivals_before = len(probe.states)
    nodes.kill("recorder")
    mcap_path = tmp_path / "killed" / "killed_0.mcap"
    n_state = 0
    with mcap_path.open("rb") as f:
        try:
            for rec in StreamReader(f, emit_chunks=False).records:
                if type(rec).__name__ == "Message":
                    n_state += 1
        except Exception:  # the torn tail
            pass
    assert not (tmp_path / "killed" / "metadata.yaml").exists()
    # Chunks close every 0.5 s: at most about a second of data (3 topics at 1 kHz) is lost.
    assert n_state >= 3 * (arrivals_before - 1000), (n_state, arrivals_before, time.monotonic() - killed_at)
    r = run_cli("recover", str(tmp_path / "killed"))
    assert r.returncode == 0, r.stderr
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "killed_recovered"]) as reader:
        assert reader.message_count >= n_state - 2


def test_resimulating_a_lockstep_recording_is_identical(nodes: Nodes, probe: Probe, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    # Its nodes over UDP: over Fast DDS's shared memory, about one run in sixty on one
    # core had controller and recorder matched yet receiving nothing ("A reader that
    # receives nothing" in docs/reliability.md; the recorder's detector is tested apart).
    over_udp(monkeypatch)
    nodes.start("recorder", "-p", f"bag_directory:={tmp_path}", "-p", "name:=lock")
    nodes.start("controller", "-p", "use_sim_time:=true")
    assert probe.spin_until(lambda: probe.setpoint_pub.get_subscription_count() > 0, 20.0)
    probe.publish_setpoint(600.0, 0.5)
    nodes.start("plant", "-p", "clock_mode:=lockstep", "-p", "publish_rate_hz:=200.0",
                "-p", "lockstep_min_subscribers:=3")  # controller, recorder, this probe
    assert probe.spin_until(lambda: len(probe.cycles) >= 60, 60.0), "\n".join(
        f"--- {name}:\n{nodes.log(name)[-1500:]}" for name in ("plant", "controller", "recorder"))
    # The plant first (its last samples reach the recorder before it goes), the recorder last.
    for name in ("plant", "controller", "recorder"):
        p = nodes.procs.pop(name)
        os.killpg(p.pid, signal.SIGINT)
        assert p.wait(timeout=30) == 0, nodes.log(name)[-2000:]
    r = subprocess.run([exe("replay"), str(tmp_path / "lock"), "--resimulate", "--json"], capture_output=True,
                       text=True, timeout=300)
    # On failure, what each node saw: the recorder's counts per topic, the plant's shutdown.
    assert r.returncode == 0, r.stdout + r.stderr + nodes.log("recorder")[-1500:] + nodes.log("plant")[-1500:]
    c = json.loads(r.stdout)
    assert c["clock_mode"] == "lockstep" and c["identical"] and c["periods"] >= 50, c


def test_topics_that_appear_later_and_sigterm(nodes: Nodes, ros: None, tmp_path: Path) -> None:
    from std_msgs.msg import String

    nodes.start("recorder", "-p", f"bag_directory:={tmp_path}", "-p", "name:=late",
                "-p", "topics:=['/cvt/*', '/late/*']", "-p", "discovery_interval_s:=0.2")
    time.sleep(2.0)  # the recorder is up before the topic exists
    node = Node("late_publisher")
    pub = node.create_publisher(String, "/late/news", 10)
    sent = 0
    end = time.monotonic() + 15.0
    while time.monotonic() < end and sent < 50:
        if pub.get_subscription_count() > 0:  # matched: the recorder found it
            pub.publish(String(data=f"item {sent}"))
            sent += 1
        rclpy.spin_once(node, timeout_sec=0.02)
    time.sleep(0.5)
    node.destroy_node()
    p = nodes.procs.pop("recorder")
    os.killpg(p.pid, signal.SIGTERM)
    assert p.wait(timeout=30) == 0, nodes.log("recorder")
    assert sent == 50
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "late"]) as reader:
        got = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages()
               if c.topic == "/late/news"]
    assert got == [f"item {i}" for i in range(50)]


def test_a_plant_stream_that_never_arrives_is_reported(nodes: Nodes, ros: None, tmp_path: Path) -> None:
    """A matched plant stream with no message, while the others came, fails the recording loudly."""
    import yaml
    from sensor_msgs.msg import JointState

    nodes.start("recorder", "-p", f"bag_directory:={tmp_path}", "-p", "name:=silent")
    node = Node("half_plant")
    state = node.create_publisher(PlantState, "/cvt/state", STREAM_QOS)
    joints = node.create_publisher(JointState, "/cvt/joint_states", STREAM_QOS)  # offered, never published
    end = time.monotonic() + 20.0
    while time.monotonic() < end and not (state.get_subscription_count() and joints.get_subscription_count()):
        rclpy.spin_once(node, timeout_sec=0.05)
    assert state.get_subscription_count() and joints.get_subscription_count(), nodes.log("recorder")
    for i in range(20):
        msg = PlantState()
        msg.period_index = i
        state.publish(msg)
        rclpy.spin_once(node, timeout_sec=0.01)
    time.sleep(1.0)
    p = nodes.procs.pop("recorder")
    os.killpg(p.pid, signal.SIGINT)
    code = p.wait(timeout=30)
    node.destroy_node()
    log = nodes.log("recorder")
    assert code == 3, log  # EXIT_INCOMPLETE
    assert re.search(r"no message recorded on /cvt/joint_states\b", log), log
    meta = yaml.safe_load((tmp_path / "silent" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["topics_without_messages"] == "/cvt/joint_states", meta["custom_data"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts["/cvt/state"] == 20 and counts.get("/cvt/joint_states", 0) == 0  # a channel comes with its first


def test_a_recorder_that_receives_nothing_says_so(nodes: Nodes, ros: None, tmp_path: Path) -> None:
    """Matched, and not even the latched parameters come: an error at once, exit 3 at the end.

    The stand-in plant offers its latched parameters and a stream but sends
    nothing, which is what a recorder whose data path is broken sees.
    """
    import yaml
    from std_msgs.msg import String

    from cvt_sim.nodes.qos import LATCHED_QOS

    nodes.start("recorder", "-p", f"bag_directory:={tmp_path}", "-p", "name:=dark")
    node = Node("dark_plant")
    params = node.create_publisher(String, "/cvt/parameters", LATCHED_QOS)
    state = node.create_publisher(PlantState, "/cvt/state", STREAM_QOS)
    end = time.monotonic() + 20.0
    while time.monotonic() < end and not (params.get_subscription_count() and state.get_subscription_count()):
        rclpy.spin_once(node, timeout_sec=0.05)
    assert params.get_subscription_count() and state.get_subscription_count(), nodes.log("recorder")
    end = time.monotonic() + 20.0
    while time.monotonic() < end and "nothing reaches this recorder" not in nodes.log("recorder"):
        time.sleep(0.2)
    log = nodes.log("recorder")
    assert "nothing reaches this recorder" in log, log
    p = nodes.procs.pop("recorder")
    os.killpg(p.pid, signal.SIGINT)
    code = p.wait(timeout=30)
    node.destroy_node()
    assert code == 3, nodes.log("recorder")
    meta = yaml.safe_load((tmp_path / "dark" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["topics_without_messages"] == "/cvt/parameters,/cvt/state", meta["custom_data"]
