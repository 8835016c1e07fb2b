<?xml version="1.0"?>
<!-- The prototype's three nodes: `ros2 launch gravsnake gravsnake.launch.xml mode:=fast`.
     Each node gets its file in share/gravsnake/config/params/, then the arguments.
     namespace:=/arm_a puts the arm's nodes, topics and actions in /arm_a; every node remaps
     /clock to the relative clock, which is /arm_a/clock there and /clock in the root, so each
     arm in lock-step has a clock of its own.
     gravsnake.launch.py is the same in Python; test/test_bringup.py checks both. -->
<launch>
  <arg name="namespace" default="" description="the arm's namespace, e.g. /arm_a (default: the root)"/>
  <arg name="dynamics" default="full" description="sim plant: full (MuJoCo) or reduced (the paper's model (10))"/>
  <arg name="mode" default="realtime" description="realtime, or fast: lock-step, use_sim_time on controller and sequencer"/>
  <arg name="robot_description" default="prototype" description="a description in config/ or a YAML path"/>
  <arg name="wing_box" default="" description="the sequencer's wing box: a name in config/wing_boxes/, a YAML path, or none"/>
  <let name="use_sim_time" value="$(eval '\'$(var mode)\' == \'fast\'')"/>

  <node pkg="gravsnake" exec="sim" name="sim" namespace="$(var namespace)" output="screen">
    <param from="$(find-pkg-share gravsnake)/config/params/sim.yaml"/>
    <param name="dynamics" value="$(var dynamics)"/>
    <param name="mode" value="$(var mode)"/>
    <param name="robot_description" value="$(var robot_description)"/>
    <remap from="/clock" to="clock"/>
  </node>
  <node pkg="gravsnake" exec="controller" name="controller" namespace="$(var namespace)" output="screen">
    <param from="$(find-pkg-share gravsnake)/config/params/controller.yaml"/>
    <param name="robot_description" value="$(var robot_description)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
    <remap from="/clock" to="clock"/>
  </node>
  <node pkg="gravsnake" exec="sequencer" name="sequencer" namespace="$(var namespace)" output="screen">
    <param from="$(find-pkg-share gravsnake)/config/params/sequencer.yaml"/>
    <param name="robot_description" value="$(var robot_description)"/>
    <param name="use_sim_time" value="$(var use_sim_time)"/>
    <param name="wing_box" value="$(var wing_box)"/>
    <remap from="/clock" to="clock"/>
  </node>
</launch>
