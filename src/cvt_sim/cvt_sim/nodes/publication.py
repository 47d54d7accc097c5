"""How the real-time plant's writers send: Fast DDS's publication mode, chosen before the node exists.

Fast DDS reads ``RMW_FASTRTPS_PUBLICATION_MODE`` once, when a process's
first node creates its participant, so the plant decides from its command
line (``-p clock_mode:=...`` and ``--params-file``) before it builds itself:

- real time: ``ASYNCHRONOUS``. A publish then only queues the sample for
  Fast DDS's sending thread, at ordinary priority, so the SCHED_FIFO
  publishing thread sleeps most of each sample interval (a synchronous
  publish to a reliable reader costs it about 20 us per message and reader).
- lockstep: the middleware's default. Each hand-over to the sending thread
  costs more than it saves when nothing waits for the wall clock (lockstep at
  1 kHz samples ran about 25 % slower asynchronous).

A mode already set in the environment is always kept.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, MutableMapping, Sequence
from typing import Any

import yaml

ENV = "RMW_FASTRTPS_PUBLICATION_MODE"
PARAMETER = "clock_mode"


def clock_mode_in(args: Sequence[str]) -> str | None:
    """The ``clock_mode`` the ROS arguments set (the last setting wins), or None."""
    found: str | None = None
    ros = False
    it = iter(args)
    for arg in it:
        if arg == "--ros-args":
            ros = True
        elif arg == "--":
            ros = False
        elif ros and arg in ("-p", "--param"):
            name, _, value = next(it, "").partition(":=")
            if name.rpartition(":")[2] == PARAMETER and value:
                found = value.strip().strip("'\"")
        elif ros and arg == "--params-file":
            found = _from_file(next(it, "")) or found
    return found


def _from_file(path: str) -> str | None:
    try:
        with open(path, encoding="utf-8") as f:
            doc = yaml.safe_load(f)
    except (OSError, yaml.YAMLError):
        return None  # rcl reports an unreadable file itself
    values = [v for v in _ros_parameters(doc) if isinstance(v, str)]
    return values[-1] if values else None


def _ros_parameters(doc: Any) -> Iterator[Any]:
    """Every ``clock_mode`` under a ``ros__parameters`` key, at any namespace depth."""
    if not isinstance(doc, dict):
        return
    for key, value in doc.items():
        if key == "ros__parameters" and isinstance(value, dict) and PARAMETER in value:
            yield value[PARAMETER]
        else:
            yield from _ros_parameters(value)


def choose(args: Sequence[str], environ: MutableMapping[str, str] = os.environ) -> str | None:
    """Set the publication mode for this process's clock mode (default real time) unless one is set.

    Returns the mode now in force, or None for the middleware's default.
    """
    if ENV in environ:
        return environ[ENV]
    if (clock_mode_in(args) or "realtime") == "realtime":
        environ[ENV] = "ASYNCHRONOUS"
        return "ASYNCHRONOUS"
    return None
