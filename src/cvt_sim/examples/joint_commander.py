"""Drive the cvt_sim plant with standard messages only: no cvt_sim import, no cvt_sim_interfaces.

Reads the spring torque from /cvt/joint_states (effort of joint spring_input)
and, every 50 ms, sends the clutch's duty on /cvt/joint_commands: a pulse
while the torque is below the target, none above it (a crude bang-bang rule).
"""

import signal
import threading

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

TARGET = 600.0  # spring torque to hold [N*m]
DUTY = 0.006    # clutch on for 0.3 ms of each 50 ms period


class JointCommander(Node):
    def __init__(self) -> None:
        super().__init__("joint_commander")
        self.torque = 0.0
        self.create_subscription(JointState, "/cvt/joint_states", self.on_state, 10)
        self.pub = self.create_publisher(JointState, "/cvt/joint_commands",
                                         QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.create_timer(0.05, self.command)

    def on_state(self, msg: JointState) -> None:
        self.torque = msg.effort[msg.name.index("spring_input")]

    def command(self) -> None:
        cmd = JointState()
        cmd.header.stamp = self.get_clock().now().to_msg()
        cmd.name = ["clutch", "pwm_period"]
        cmd.position = [DUTY if self.torque < TARGET else 0.0, 0.05]
        self.pub.publish(cmd)


def main() -> None:
    # Ctrl-C sets a flag and the loop ends between callbacks: rclpy's own handler would
    # shut the context down under a message being taken (a RuntimeError, exit 1).
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.set())
    node = JointCommander()
    while not stop.is_set():
        rclpy.spin_once(node, timeout_sec=0.1)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == "__main__":
    main()
