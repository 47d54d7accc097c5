"""Fixtures of the ROS tests: an rclpy context, the process harness, a probe node."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is installed by launch_scripts/setup")

from nodes_harness import Nodes, Probe  # noqa: E402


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
    bad = [k for k, c in codes.items() if c != 0]
    if bad:  # pytest.fail prints its text whole, where an assertion's would be cut
        pytest.fail(f"exit codes {codes}\n" + "\n".join(n.report(k) for k in bad))


@pytest.fixture
def probe(ros: None, request: pytest.FixtureRequest) -> Iterator[Probe]:
    p = Probe("probe_" + request.node.name.replace("[", "_").replace("]", "").replace("-", "_")[:40])
    yield p
    p.close()
