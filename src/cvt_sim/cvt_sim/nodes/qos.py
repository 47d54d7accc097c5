"""The QoS of every stream, chosen per role (see the README's QoS section)."""

from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# No QoS event handlers. rclpy gives every publisher and subscription two by default
# (a warning for an incompatible QoS or type), and an executor visits each on every
# wake-up: ~6 us a handler a round, a third of a 1 kHz reader's executor cost. Our
# own streams and markers go without (the other side's handler still warns); the
# readers other nodes write to (commands, setpoints, previews) keep theirs.
QUIET_PUB = PublisherEventCallbacks(use_default_callbacks=False)
QUIET_SUB = SubscriptionEventCallbacks(use_default_callbacks=False)

# Samples and reports: reliable so recorders and tests see every one; a deep
# queue absorbs bursts (a late real-time wake-up publishes its backlog at once).
STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
# Lockstep runs as fast as its readers allow: keep-all lets a reliable reader that
# falls behind (a recorder) hold the writer back instead of losing samples.
LOCKSTEP_STREAM_QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.VOLATILE)
# Commands, setpoints and previews: reliable, and deep enough that a recorder as
# far behind as lockstep's keep-all streams let it fall (Fast DDS holds 5000 samples
# a writer) still gets every one: with 100, a lockstep soak at 200 Hz samples (ten a
# period) lost commands while its recorder caught up.
COMMAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.RELIABLE)
# The real-time control path's readers (the controller's state and preview, the
# plant's commands): best effort. A reliable reader delivers in order, so one
# lost packet holds back every later sample until the writer resends it, which
# DDS does at its heartbeat (Fast DDS: 3 s): on a lossy link the loop would stop
# for seconds. A late sample is worth nothing here (the plant refuses a stale
# command); the next comes one sample or period later. The writers stay reliable,
# so a recorder (reliable reader) still gets every message. Lockstep, where
# nothing may be lost and time waits, keeps reliable readers. Depth 100: a burst
# that arrives while the executor is busy is not cut.
REALTIME_CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                                  reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
# Where only the newest value matters to the reader (the controller's setpoint).
LATEST_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE)
# State that a late joiner needs (the run's parameters): the last one, kept for it.
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# A viewer's readers (the live view): best effort, so that a viewer that falls
# behind loses messages, never holds back a writer (a lockstep plant's keep-all
# streams wait for every reliable reader).
VIEWER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
