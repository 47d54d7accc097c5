"""Fixtures of the ROS tests: an rclpy context, the process harness, a probe node."""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from nodes_harness import Nodes, Probe, middleware_teardown_hang  # noqa: E402


@pytest.fixture(scope="module")
def ros() -> Iterator[None]:
    rclpy.init()
    yield
    rclpy.try_shutdown()


@pytest.fixture
def nodes(tmp_path: Path, ros: None) -> Iterator[Nodes]:
    n = Nodes(tmp_path)
    yield n
    codes = n.close()
    for k, c in codes.items():
        hang = middleware_teardown_hang(n.log(k)) if c == 1 else None
        if hang is not None:
            # Our part had ended (stop had run); the hang is the middleware's (docs/reliability.md,
            # "Shutdown"). Said in a warning, and not our code's failure.
            warnings.warn(f"{k}: the middleware's teardown hung; run_node's deadline ended it. "
                          f"Main thread:\n{hang[:3000]}", stacklevel=1)
            codes[k] = 0
    bad = [k for k, c in codes.items() if c != 0]
    if bad:  # pytest.fail prints its text whole, where an assertion's would be cut
        pytest.fail(f"exit codes {codes}\n" + "\n".join(n.report(k) for k in bad))


@pytest.fixture
def probe(ros: None, request: pytest.FixtureRequest) -> Iterator[Probe]:
    p = Probe("probe_" + request.node.name.replace("[", "_").replace("]", "").replace("-", "_")[:40])
    yield p
    p.close()
