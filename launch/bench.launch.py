"""The emulated CANopen bench: ``ros2 launch gravsnake bench.launch.py``.

The same as bench.launch.xml: the simulator plays the arm's CANopen devices on the bus
(interface canopen, on the wall clock), and hardware.launch.py's nodes drive it as they drive
the real arm. hardware.launch.py is included, not copied, so the bench runs the very nodes and
parameters a real bench runs; only the other end of the bus differs. test/test_bringup.py checks
the names without importing launch.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def params_file(node: str):
    return PathJoinSubstitution([FindPackageShare("gravsnake"), "config", "params", node + ".yaml"])


def generate_launch_description():
    namespace = LaunchConfiguration("namespace")
    dynamics = LaunchConfiguration("dynamics")
    robot_description = LaunchConfiguration("robot_description")
    bus_interface = LaunchConfiguration("bus_interface")
    bus_channel = LaunchConfiguration("bus_channel")
    wing_box = LaunchConfiguration("wing_box")
    autostart = LaunchConfiguration("autostart")
    hardware = PathJoinSubstitution([FindPackageShare("gravsnake"), "launch", "hardware.launch.py"])
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description="the arm's namespace, e.g. /arm_a (default: the root)"),
        DeclareLaunchArgument("dynamics", default_value="full",
                              description="sim plant: full (MuJoCo) or reduced (the paper's model (10))"),
        DeclareLaunchArgument("robot_description", default_value="prototype",
                              description="a description in config/ or a YAML path"),
        DeclareLaunchArgument("bus_interface", default_value="udp_multicast",
                              description="python-can interface the sim and the hardware node share"),
        DeclareLaunchArgument("bus_channel", default_value="",
                              description="the bus channel; empty: the robot description's"),
        DeclareLaunchArgument("autostart", default_value="false",
                              description="configure and activate the hardware node at start-up: true for a bench "
                                          "that runs by itself"),
        DeclareLaunchArgument("wing_box", default_value="",
                              description="the sequencer's wing box: a name in config/wing_boxes/, a YAML path, or none"),
        Node(package="gravsnake", executable="sim", name="sim", namespace=namespace, output="screen",
             parameters=[params_file("sim"), {"interface": "canopen", "bus_interface": bus_interface,
                                              "bus_channel": bus_channel, "robot_description": robot_description,
                                              "dynamics": dynamics, "mode": "realtime"}],
             remappings=[("/clock", "clock")]),
        IncludeLaunchDescription(PythonLaunchDescriptionSource(hardware), launch_arguments={
            "namespace": namespace, "robot_description": robot_description, "bus_interface": bus_interface,
            "bus_channel": bus_channel, "autostart": autostart, "wing_box": wing_box}.items()),
    ])
