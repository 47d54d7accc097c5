"""Plant, controller and setpoint with the package's parameter file.

    ros2 launch cvt_sim hil.launch.py [clock_mode:=realtime|lockstep] [strategy:=threshold|optimal|predictive]
                                      [setpoint:=600.0] [publish_rate_hz:=1000.0] [with_setpoint:=true]
                                      [live_view:=false] [live_view_port:=8765]
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    params = os.path.join(get_package_share_directory("cvt_sim"), "config", "cvt_sim.yaml")
    clock_mode = LaunchConfiguration("clock_mode")
    use_sim_time = PythonExpression(["'", clock_mode, "' == 'lockstep'"])
    return LaunchDescription([
        DeclareLaunchArgument("clock_mode", default_value="realtime", description="realtime or lockstep"),
        DeclareLaunchArgument("strategy", default_value="threshold",
                              description="threshold, optimal or predictive (cvt_sim.model.strategy.Strategy)"),
        DeclareLaunchArgument("setpoint", default_value="600.0", description="constant torque setpoint [N*m]"),
        DeclareLaunchArgument("publish_rate_hz", default_value="1000.0", description="plant sample rate [Hz]"),
        DeclareLaunchArgument("with_setpoint", default_value="true", description="start the setpoint node"),
        DeclareLaunchArgument("live_view", default_value="false",
                              description="start the Foxglove live view (ws://127.0.0.1:live_view_port)"),
        DeclareLaunchArgument("live_view_port", default_value="8765", description="the live view's port"),
        Node(package="cvt_sim", executable="plant", name="plant", output="screen",
             parameters=[params, {"clock_mode": clock_mode,
                                  "publish_rate_hz": LaunchConfiguration("publish_rate_hz")}]),
        Node(package="cvt_sim", executable="controller", name="controller", output="screen",
             parameters=[params, {"strategy": LaunchConfiguration("strategy"), "use_sim_time": use_sim_time,
                                  "wait_for_setpoint": LaunchConfiguration("with_setpoint")}]),
        Node(package="cvt_sim", executable="setpoint", name="setpoint", output="screen",
             condition=IfCondition(LaunchConfiguration("with_setpoint")),
             parameters=[{"profile": "constant", "value": LaunchConfiguration("setpoint"),
                          "use_sim_time": use_sim_time}]),
        Node(package="cvt_sim", executable="live_view", name="live_view", output="screen",
             condition=IfCondition(LaunchConfiguration("live_view")),
             parameters=[{"port": LaunchConfiguration("live_view_port")}]),
    ])
