"""The arm on its CANopen bus: ``ros2 launch gravsnake hardware.launch.py bus_interface:=socketcan``.

The same as hardware.launch.xml: the hardware node drives the bus, the controller and the
sequencer run on the wall clock; each node gets its file in share/gravsnake/config/params/, then
the arguments; ``namespace:=/arm_a`` puts the arm in /arm_a, and every node remaps /clock to the
relative ``clock``. bench.launch.py includes this file. test/test_bringup.py checks the names
without importing launch.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def params_file(node: str):
    return PathJoinSubstitution([FindPackageShare("gravsnake"), "config", "params", node + ".yaml"])


def generate_launch_description():
    namespace = LaunchConfiguration("namespace")
    robot_description = LaunchConfiguration("robot_description")
    bus_interface = LaunchConfiguration("bus_interface")
    bus_channel = LaunchConfiguration("bus_channel")
    wing_box = LaunchConfiguration("wing_box")
    autostart = LaunchConfiguration("autostart")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description="the arm's namespace, e.g. /arm_a (default: the root)"),
        DeclareLaunchArgument("robot_description", default_value="prototype",
                              description="a description in config/ or a YAML path"),
        DeclareLaunchArgument("bus_interface", default_value="udp_multicast",
                              description="python-can interface: socketcan on a real bus, udp_multicast for the emulated bench"),
        DeclareLaunchArgument("bus_channel", default_value="",
                              description="the bus channel (e.g. can0); empty: the robot description's"),
        DeclareLaunchArgument("autostart", default_value="false",
                              description="configure and activate the hardware node at start-up (the emulated "
                                          "bench); false: by hand (ros2 lifecycle set)"),
        DeclareLaunchArgument("wing_box", default_value="",
                              description="the sequencer's wing box: a name in config/wing_boxes/, a YAML path, or none"),
        Node(package="gravsnake", executable="hardware", name="hardware", namespace=namespace, output="screen",
             parameters=[params_file("hardware"), {"robot_description": robot_description,
                                                   "bus_interface": bus_interface, "bus_channel": bus_channel,
                                                   "autostart": autostart}],
             remappings=[("/clock", "clock")]),
        Node(package="gravsnake", executable="controller", name="controller", namespace=namespace, output="screen",
             parameters=[params_file("controller"), {"robot_description": robot_description,
                                                     "use_sim_time": False}],
             remappings=[("/clock", "clock")]),
        Node(package="gravsnake", executable="sequencer", name="sequencer", namespace=namespace, output="screen",
             parameters=[params_file("sequencer"), {"robot_description": robot_description,
                                                    "use_sim_time": False, "wing_box": wing_box}],
             remappings=[("/clock", "clock")]),
    ])
