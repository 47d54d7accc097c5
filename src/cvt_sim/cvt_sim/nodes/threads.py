"""The plant's simulation threads end the same way: quietly when ROS shuts down under them."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .plant import PlantNode


def run_guarded(node: PlantNode, cond: threading.Condition, loop: Callable[[], None]) -> None:
    """Run ``loop``; an exception while the node still runs is fatal (exit code 1), one raised
    because SIGINT/SIGTERM shut ROS down is not. Either way the node stops running and every
    thread waiting on ``cond`` wakes to see it."""
    import rclpy

    try:
        loop()
    except Exception as exc:
        if node.running and rclpy.ok():
            node.get_logger().fatal(f"simulation stopped: {exc!r}")
            node.fail(1)
            raise
    finally:
        node.running = False
        with cond:
            cond.notify_all()
