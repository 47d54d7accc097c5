"""What the nodes share: model parameters as ROS parameters, QoS, message conversions."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..model import FIELDS, Parameters

# Samples and reports: reliable so recorders and tests see every one; a deep
# queue absorbs bursts (a late real-time wake-up publishes its backlog at once).
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
LOCKSTEP_STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.VOLATILE)
# Commands and setpoints: reliable; the plant and controller use the latest, a
# recorder that falls behind a little still gets every one.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)
# The real-time control path's readers (the controller's state and preview, the
# plant's commands): best effort. A reliable reader delivers in order, so one
# lost packet holds back every later sample until the writer resends it, which
# DDS does at its heartbeat (Fast DDS: 3 s): on a lossy link the loop would stop
# for seconds. A late sample is worth nothing here (the plant refuses a stale
# command); the next comes one sample or period later. The writers stay reliable,
# so a recorder (reliable reader) still gets every message. Lockstep, where
# nothing may be lost and time waits, keeps reliable readers. Depth as the
# command stream's: a burst that arrives while the executor is busy is not cut.
REALTIME_CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                  reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
# Where only the newest value matters to the reader (the controller's setpoint).
LATEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE)
# State that a late joiner needs (the run's parameters): the last one, kept for it.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def declare_model_parameters(node: Node) -> Parameters:
    """Declare every model field as a ROS parameter with unit, range and the paper's default."""
    defaults = Parameters()
    for spec in FIELDS:
        lo = spec.low if math.isfinite(spec.low) else -1e300
        hi = spec.high if math.isfinite(spec.high) else 1e300
        desc = ParameterDescriptor(
            description=f"{spec.description} [{spec.unit}], allowed {spec.range_text()}",
            floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)],
        )
        node.declare_parameter(spec.name, float(getattr(defaults, spec.name)), desc)
    return read_model_parameters(node)


def read_model_parameters(node: Node) -> Parameters:
    values = {spec.name: node.get_parameter(spec.name).value for spec in FIELDS}
    return Parameters.from_mapping(values, source=node.get_name())


def validate_changes(current: Parameters, params: list[Parameter]) -> tuple[Parameters | None, str]:
    """The parameters after ``params``, or None and the reason (field and range) they are refused."""
    names = {f.name for f in FIELDS}
    changes = {p.name: p.value for p in params if p.name in names}
    if not changes:
        return current, ""
    try:
        return current.replace(**changes), ""
    except ValueError as exc:
        return None, str(exc)


def check_unknown_overrides(node: Node) -> None:
    """A parameter given (file or -p) that the node does not declare is a typo: refuse it by name.

    rclpy would ignore it silently and run with the default instead.
    """
    import difflib

    given = getattr(node, "_parameter_overrides", {})
    declared = set(node._parameters)
    unknown = sorted(name for name in given if name not in declared)
    if unknown:
        hints = []
        for name in unknown:
            close = difflib.get_close_matches(name, sorted(declared), n=1)
            hints.append(f"{name!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise ValueError(f"unknown parameter {', '.join(hints)} for node {node.get_name()}: "
                         f"see `ros2 param describe` or the README for the declared ones")


def refused(reason: str) -> SetParametersResult:
    return SetParametersResult(successful=False, reason=reason)


def accepted() -> SetParametersResult:
    return SetParametersResult(successful=True)


class RateLimitedLog:
    """At most one log line per key every ``interval`` seconds, with a count of the rest."""

    def __init__(self, node: Node, interval: float = 2.0) -> None:
        self._node = node
        self._interval = interval
        self._last: dict[str, float] = {}
        self._dropped: dict[str, int] = {}

    def warn(self, key: str, text: str) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) >= self._interval:
            extra = self._dropped.pop(key, 0)
            suffix = f" ({extra} more like this since the last report)" if extra else ""
            self._node.get_logger().warning(text + suffix)
            self._last[key] = now
        else:
            self._dropped[key] = self._dropped.get(key, 0) + 1


def stamp_from_ns(ns: int) -> Any:
    from builtin_interfaces.msg import Time

    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def seconds_from_stamp(stamp: Any) -> float:
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def _drain(executor: Any, progress: Callable[[], int], *, quiet: float = 0.3, limit: float = 10.0) -> None:
    """Spin until ``progress()`` has not moved for ``quiet`` s (at most ``limit`` s).

    Messages a reader has already acknowledged sit in its queue: a recorder
    stopped without taking them would lose what its publishers consider sent.
    """
    end = time.monotonic() + limit
    last, since = progress(), time.monotonic()
    while time.monotonic() < end and time.monotonic() - since < quiet:
        executor.spin_once(timeout_sec=0.05)
        now = progress()
        if now != last:
            last, since = now, time.monotonic()


def run_node(make: "Callable[[], Node]", name: str, args: list[str] | None = None) -> None:
    """``main`` of every node: init, spin until SIGINT/SIGTERM, stop, destroy, shut down.

    A ValueError while constructing (a bad start-up parameter) is printed with
    its reason and the process exits 2.
    """
    import signal
    import sys
    import threading

    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    # Our own SIGINT/SIGTERM handling, so that background threads stop before
    # the ROS context goes (rclpy's handler would shut it down under them).
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)

    # The handler only sets a flag: an exception raised from it inside rclpy's C++
    # (a take in progress) comes out as an unrelated RuntimeError.
    stop_requested = threading.Event()

    def interrupt(signum: int, frame: Any) -> None:
        stop_requested.set()

    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    node = None
    try:
        node = make()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        finished = getattr(node, "finished", None)  # a node that ends on its own (replay) sets this Event
        while rclpy.ok() and not stop_requested.is_set() and not (finished is not None and finished.is_set()):
            executor.spin_once(timeout_sec=0.1)  # returns often enough to see the flags
        progress = getattr(node, "drain_progress", None)  # a recorder: take what already arrived
        if callable(progress) and rclpy.ok():
            _drain(executor, progress)
    except KeyboardInterrupt:
        pass
    except (ValueError, ParameterException) as exc:
        if node is not None:
            raise
        # A bad start-up parameter (from a file or -p): its name and the allowed range.
        print(f"{name}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        if node is not None:
            stop = getattr(node, "stop", None)
            if callable(stop):
                stop()  # background threads first, before their publishers go
            node.destroy_node()
        rclpy.try_shutdown()
    code = int(getattr(node, "exit_code", 0) or 0)
    if code:
        raise SystemExit(code)
