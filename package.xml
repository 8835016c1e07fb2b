<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>gravsnake</name>
  <version>0.1.0</version>
  <description>
    Closed-loop deployment of a gravity-assisted underactuated snake arm inside aircraft
    wing boxes (Roy and Asada): the controller, the deployment sequencer and a simulated
    robot with reduced and full (MuJoCo) dynamics.
  </description>
  <maintainer email="dev@gravsnake.invalid">gravsnake developers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>gravsnake_interfaces</depend>
  <depend>sensor_msgs</depend>
  <depend>std_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>rosgraph_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>action_msgs</depend>
  <depend>unique_identifier_msgs</depend>
  <depend>rcl_interfaces</depend>
  <depend>ament_index_python</depend>
  <!-- a ROS_DOMAIN_ID of its own for the demo and for each test session -->
  <exec_depend>domain_coordinator</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-canopen</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- the paper's figures (gravsnake_control/app/figures.py) -->
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- gravsnake campaign (gravsnake_sim/campaign): tasks on Dask, results in Parquet -->
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-distributed</exec_depend>
  <!-- Not in rosdep's Debian keys: from PyPI (requirements.lock; docs/install.md). -->
  <exec_depend>python3-mujoco-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-mcap-ros2-support-pip</exec_depend>
  <exec_depend>python3-pyarrow-pip</exec_depend>
  <!-- publishes the TF tree of the URDF that `ros2 run gravsnake urdf` writes -->
  <exec_depend>robot_state_publisher</exec_depend>
  <!-- launch/gravsnake.launch.{xml,py} (ros2 launch; not in the wheels, docs/install.md) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>launch_xml</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- urdf_parser_py: the URDF test parses what we generate, as robot_state_publisher would -->
  <test_depend>urdfdom_py</test_depend>
  <!-- test/test_workspace.py: parses this file, builds both packages with colcon -->
  <test_depend>python3-catkin-pkg</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
