"""Each node's health as a diagnostic status: the levels /diagnostics reports, and their thresholds as data.

No ROS here: the nodes pass in what they count, once a second, and publish
the :class:`Status` as diagnostic_msgs/DiagnosticStatus. A level is the worst
of its rules: each rule of :data:`THRESHOLDS` names the figure it reads, the
level it raises and the bound (documented in docs/reliability.md).
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field


class Level(enum.IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


@dataclass(frozen=True)
class Rule:
    """``figure`` above ``bound`` (below it, with ``below``) raises ``level``, saying ``text``."""

    node: str
    figure: str
    level: Level
    bound: float
    text: str
    below: bool = False

    def raised(self, figures: Mapping[str, float]) -> bool:
        if self.figure not in figures:
            return False
        v = figures[self.figure]
        return v < self.bound if self.below else v > self.bound


# What raises a node's level, per second of counts (the nodes' figures by name).
THRESHOLDS: tuple[Rule, ...] = (
    Rule("plant", "overloaded", Level.ERROR, 0.5, "cannot hold its sample rate (the overload detector)"),
    Rule("plant", "cpu_per_sample_share", Level.WARN, 0.8, "CPU per sample above 80 % of the sample interval"),
    Rule("plant", "overrun_share", Level.WARN, 0.01,
         "more than 1 % of the last second's samples a whole interval late"),
    Rule("plant", "watchdog_active", Level.WARN, 0.5, "watchdog: no command for its timeout, switches released"),
    Rule("plant", "new_refused_commands", Level.WARN, 0.5, "commands refused in the last second"),
    Rule("plant", "new_foreign_commands", Level.WARN, 0.5,
         "commands from a second publisher refused in the last second"),
    Rule("plant", "new_dropped_commands", Level.WARN, 0.5, "commands dropped (fault injection) in the last second"),
    Rule("plant", "new_late_commands", Level.WARN, 0.5, "commands late for their boundary in the last second"),
    Rule("controller", "solve_share_max", Level.ERROR, 1.0, "a solve took longer than its period"),
    Rule("controller", "solve_share_max", Level.WARN, 0.5, "a solve took more than half its period"),
    Rule("controller", "guard_share", Level.WARN, 0.5,
         "the solve guard lengthened most of the last second's periods (answers too slow for the shortest)"),
    Rule("recorder", "write_failed", Level.ERROR, 0.5, "the bag could not be written"),
    Rule("recorder", "streams_silent", Level.ERROR, 0.5, "matched plant streams deliver nothing"),
    Rule("recorder", "disk_free_mb", Level.ERROR, 100.0, "less than 100 MB free on the bag's disk", below=True),
    Rule("recorder", "new_lost_messages", Level.WARN, 0.5, "messages lost in the last second"),
    Rule("recorder", "disk_free_mb", Level.WARN, 1000.0, "less than 1 GB free on the bag's disk", below=True),
)


@dataclass(frozen=True)
class Status:
    """One node's diagnostic status: level, a one-line message, and its figures as text."""

    name: str
    level: Level
    message: str
    values: dict[str, str] = field(default_factory=dict)


def judge(node: str, figures: Mapping[str, float], shown: Mapping[str, object]) -> Status:
    """The status of ``node`` from its ``figures`` (read by the rules) and what else it ``shown``s."""
    level, why = Level.OK, []
    for rule in THRESHOLDS:
        if rule.node == node and rule.raised(figures):
            if rule.level > level:
                level, why = rule.level, [rule.text]
            elif rule.level == level and rule.text not in why:
                why.append(rule.text)
    message = "; ".join(why) if why else "ok"
    values = {k: _text(v) for k, v in {**figures, **shown}.items()}
    return Status(status_name(node), level, message, values)


def status_name(node: str) -> str:
    """The DiagnosticStatus name of ``node``'s health."""
    return f"cvt_sim: {node}"


def _text(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


class Deltas:
    """Counts since the last report: ``new(name, total)`` is the growth of ``total`` since then.

    ``start`` gives the totals at the start, by name, and ``default`` the start of
    every other name: the first report then counts from there. Without either, a
    count has nothing to compare with on its first report (0).
    """

    def __init__(self, *, default: float | None = None, **start: float) -> None:
        self._last: dict[str, float] = dict(start)
        self._default = default

    def new(self, name: str, total: float) -> float:
        before = self._last.get(name, total if self._default is None else self._default)
        self._last[name] = total
        return total - before


__all__ = ["THRESHOLDS", "Deltas", "Level", "Rule", "Status", "judge", "status_name"]
