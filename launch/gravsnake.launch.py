"""The prototype's three nodes: ``ros2 launch gravsnake gravsnake.launch.py mode:=fast``.

The same as gravsnake.launch.xml: each node gets its file in share/gravsnake/config/params/,
then the arguments; ``namespace:=/arm_a`` puts the arm in /arm_a, and every node remaps /clock
to the relative ``clock`` (/arm_a/clock there, /clock in the root). test/test_bringup.py checks
the names without importing launch.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution, PythonExpression
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def params_file(node: str):
    return PathJoinSubstitution([FindPackageShare("gravsnake"), "config", "params", node + ".yaml"])


def generate_launch_description():
    namespace = LaunchConfiguration("namespace")
    dynamics = LaunchConfiguration("dynamics")
    mode = LaunchConfiguration("mode")
    robot_description = LaunchConfiguration("robot_description")
    wing_box = LaunchConfiguration("wing_box")
    use_sim_time = PythonExpression(["'", mode, "' == 'fast'"])
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="",
                              description="the arm's namespace, e.g. /arm_a (default: the root)"),
        DeclareLaunchArgument("dynamics", default_value="full",
                              description="sim plant: full (MuJoCo) or reduced (the paper's model (10))"),
        DeclareLaunchArgument("mode", default_value="realtime",
                              description="realtime, or fast: lock-step, use_sim_time on controller and sequencer"),
        DeclareLaunchArgument("robot_description", default_value="prototype",
                              description="a description in config/ or a YAML path"),
        DeclareLaunchArgument("wing_box", default_value="",
                              description="the sequencer's wing box: a name in config/wing_boxes/, a YAML path, or none"),
        Node(package="gravsnake", executable="sim", name="sim", namespace=namespace, output="screen",
             parameters=[params_file("sim"), {"dynamics": dynamics, "mode": mode,
                                              "robot_description": robot_description}],
             remappings=[("/clock", "clock")]),
        Node(package="gravsnake", executable="controller", name="controller", namespace=namespace, output="screen",
             parameters=[params_file("controller"), {"robot_description": robot_description,
                                                     "use_sim_time": use_sim_time}],
             remappings=[("/clock", "clock")]),
        Node(package="gravsnake", executable="sequencer", name="sequencer", namespace=namespace, output="screen",
             parameters=[params_file("sequencer"), {"robot_description": robot_description,
                                                    "use_sim_time": use_sim_time, "wing_box": wing_box}],
             remappings=[("/clock", "clock")]),
    ])
