"""What every node shares: a base class with explicit lifecycle hooks, parameters from tables, ``main``.

:class:`CvtNode` declares what :func:`run_node` drives: ``finished`` (set
it to end the process), ``exit_code``, :meth:`CvtNode.drain_progress`
(what to wait for before stopping) and :meth:`CvtNode.stop` (threads
first, while the ROS context still stands). Parameters are declared from
tables of :class:`~cvt_sim.model.params.FieldSpec` rows: one descriptor
and one validator per row, at start-up and for runtime changes alike.
"""

from __future__ import annotations

import datetime
import difflib
import faulthandler
import gc
import itertools
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from ..model.params import FIELDS, FieldSpec, Parameters
from ..model.refusal import Refusal
from ..wire.convert import stamp_parts

_BIG = 1e300  # ROS ranges are closed and finite: "unbounded" as a very large bound
# Once the node's own work is done (``stop`` has run: the bag is closed), the middleware's
# teardown gets this long [s]; then every thread's stack is printed under the banner
# TEARDOWN_HANG_BANNER and the process exits 1, so a hang inside it never keeps a node alive.
TEARDOWN_GRACE_S = 5.0
TEARDOWN_HANG_BANNER = f"Timeout ({datetime.timedelta(seconds=TEARDOWN_GRACE_S)})!"  # faulthandler's words


def ros_time(ns: int) -> Time:
    sec, nsec = stamp_parts(ns)
    return Time(sec=int(sec), nanosec=int(nsec))


def seconds_from_stamp(stamp: Any) -> float:
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9


def descriptor(spec: FieldSpec) -> ParameterDescriptor:
    """The ROS descriptor of a table row: description with unit and range, read-only, and the range itself."""
    unit = f" [{spec.unit}]" if spec.unit and spec.unit != "-" else ""
    d = ParameterDescriptor(description=f"{spec.description}{unit}, allowed {spec.range_text()}",
                            read_only=spec.read_only)
    if spec.choices:
        d.additional_constraints = spec.range_text()
    lo = spec.low if math.isfinite(spec.low) else -_BIG
    hi = spec.high if math.isfinite(spec.high) else _BIG
    if spec.kind is float:
        d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    elif spec.kind is int:
        d.integer_range = [IntegerRange(from_value=int(max(lo, -2**63)), to_value=int(min(hi, 2**63 - 1)), step=1)]
    return d


class CvtNode(Node):
    """A cvt_sim node: parameters from tables, and the hooks :func:`run_node` uses."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.finished = threading.Event()  # set: run_node ends the process (a replay that is done, a failure)
        self.exit_code = 0

    # -- hooks of run_node ---------------------------------------------------------
    def drain_progress(self) -> int | None:
        """A count that grows while messages that already arrived are taken (None: nothing to drain).

        run_node spins until it stops moving before calling :meth:`stop`.
        """
        return None

    def stop(self) -> None:
        """Stop background threads; called before the node is destroyed, the context still up."""

    # -- parameters ------------------------------------------------------------------
    def declare_settings(self, table: Iterable[FieldSpec], defaults: dict[str, Any] | None = None, *,
                         errors: list[str] | None = None) -> dict[str, Any]:
        """Declare every row of ``table``; the checked values by name.

        A value given at start (a parameter file, ``-p``) that the row refuses
        stops the node with the row's message (run_node exits 2), or, with
        ``errors``, is noted there and the row declared with its default (a
        lifecycle node refuses to configure instead).
        """
        given = self._parameter_overrides  # rclpy has no public view of the overrides
        out: dict[str, Any] = {}
        for spec in table:
            default = (defaults or {}).get(spec.name, spec.default)
            value = given[spec.name].value if spec.name in given else default
            try:
                out[spec.name] = spec.check(value)
            except ValueError as exc:
                if errors is None:
                    raise
                errors.append(str(exc))
                out[spec.name] = spec.check(default)
                self.declare_parameter(spec.name, out[spec.name], descriptor(spec), ignore_override=True)
                continue
            self.declare_parameter(spec.name, spec.check(default), descriptor(spec))
        return out

    def current_settings(self, table: Iterable[FieldSpec]) -> dict[str, Any]:
        """The checked values of ``table``'s (declared) rows as the node holds them now."""
        return {spec.name: spec.check(self.get_parameter(spec.name).value) for spec in table}

    def declare_model(self) -> Parameters:
        """The model's fields (FIELDS) as parameters, the parameter file's values as defaults."""
        values = self.declare_settings(FIELDS, Parameters().as_dict())
        return Parameters.from_mapping(values, source=self.get_name())

    def refuse_unknown_overrides(self) -> None:
        """A parameter given (file or -p) that the node does not declare is a typo: refuse it by name.

        rclpy would ignore it silently and run with the default instead.
        """
        declared = set(self._parameters)
        unknown = sorted(name for name in self._parameter_overrides if name not in declared)
        if unknown:
            hints = []
            for name in unknown:
                close = difflib.get_close_matches(name, sorted(declared), n=1)
                hints.append(f"{name!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
            raise ValueError(f"unknown parameter {', '.join(hints)} for node {self.get_name()}: "
                             f"see `ros2 param describe` or the README for the declared ones")


def take_queued(sub: Any, limit: int | None = 500, *, raw: bool = True) -> Iterator[tuple[Any, Any]]:
    """(bytes, info) of what is queued on a subscription (``raw`` False: (message, info)), at most
    ``limit`` (then back to the executor: a stream faster than its reader must not keep one
    callback going for ever); ``limit`` None takes until the queue is empty (a poller's drain)."""
    with sub.handle:
        for _ in range(limit) if limit is not None else itertools.count():
            got = sub.handle.take_message(sub.msg_type, raw)
            if got is None:
                return
            yield got


def unacknowledged(pubs: Iterable[Any], timeout: float) -> list[str]:
    """The topics of ``pubs`` some reliable reader has not acknowledged everything on, after
    waiting for them all at most ``timeout`` [s] together (a node's last messages at stop)."""
    from rclpy.duration import Duration

    end = time.monotonic() + timeout
    return [pub.topic_name for pub in pubs
            if not pub.wait_for_all_acked(Duration(nanoseconds=max(int((end - time.monotonic()) * 1e9), 0)))]


def checked_changes(table: Iterable[FieldSpec], params: list[Parameter[Any]]) -> dict[str, Any]:
    """The changed values of ``table``'s rows among ``params``, checked; a bad one raises its Refusal."""
    rows = {spec.name: spec for spec in table}
    return {p.name: rows[p.name].check(p.value) for p in params if p.name in rows}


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

    def warn(self, key: str, text: str | Callable[[], str]) -> None:
        """``text``, or what it returns when a line is due (for text that is costly to make)."""
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) >= self._interval:
            extra = self._dropped.pop(key, 0)
            suffix = f" ({extra} more like this since the last report)" if extra else ""
            self._node.get_logger().warning((text if isinstance(text, str) else text()) + suffix)
            self._last[key] = now
        else:
            self._dropped[key] = self._dropped.get(key, 0) + 1

    def refusal(self, what: str, refusal: Refusal) -> None:
        """One line per kind and field of refusal."""
        self.warn(refusal.key, f"{what} refused: {refusal}")


def _drain(executor: SingleThreadedExecutor, progress: Callable[[], int | None], *, quiet: float = 0.3,
           limit: float = 10.0) -> None:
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


def run_node(make: Callable[[], CvtNode], name: str, args: list[str] | None = None) -> None:
    """``main`` of every node: init, spin until SIGINT/SIGTERM or ``finished``, drain, stop, destroy, shut down.

    A ValueError while constructing (a bad start-up parameter) is printed with
    its reason and the process exits 2. The node's ``exit_code`` is the process's.
    """
    # A crash in the middleware's C code prints every thread's Python stack, not just "-11".
    faulthandler.enable()
    # ``kill -USR1 <pid>`` prints them too, without stopping it: where a node that will not exit is.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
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
    node: CvtNode | None = None
    executor: SingleThreadedExecutor | None = None
    try:
        node = make()
        # Everything built so far lives as long as the node: out of the collector's sight,
        # a full collection takes microseconds, not the 10-60 ms that stalled real-time
        # publishing (the GIL is held throughout).
        gc.freeze()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and not stop_requested.is_set() and not node.finished.is_set():
            executor.spin_once(timeout_sec=0.1)  # returns often enough to see the flags
        if node.drain_progress() is not None and rclpy.ok():
            _drain(executor, node.drain_progress)
    except KeyboardInterrupt:
        pass
    except (ValueError, ParameterException) as exc:
        if node is not None:
            raise
        # A bad start-up parameter (from a file or -p): its name and the allowed range.
        print(f"{name}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    finally:
        if executor is not None:
            executor.shutdown()  # it holds the node: let go of it, so the collection below frees it
            executor = None
        if node is not None:
            node.stop()  # background threads first, before their publishers go
        # faulthandler's watchdog needs no GIL: it fires while the main thread is stuck in C.
        # It goes with the interpreter; the alarm's default action also ends a hang after that.
        faulthandler.dump_traceback_later(TEARDOWN_GRACE_S, exit=True)
        signal.alarm(int(2 * TEARDOWN_GRACE_S))
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        exit_code = node.exit_code if node is not None else 0
        # What gc.freeze() kept out of the collector's sight is collected now: a cycle
        # among those objects held the context, whose DDS participant then outlived the
        # process, its shared-memory segments left in /dev/shm (0.5 MB a run and more).
        node = None
        gc.unfreeze()
        gc.collect()
    if exit_code:
        raise SystemExit(exit_code)
