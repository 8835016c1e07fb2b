<?xml version="1.0"?>
<!-- The emulated CANopen bench: `ros2 launch gravsnake bench.launch.xml`. The simulator plays the
     arm's CANopen devices on the bus (interface canopen, on the wall clock), and
     hardware.launch.xml's nodes drive it as they drive the real arm. hardware.launch.xml is
     included, not copied, so the bench runs the very nodes and parameters a real bench runs;
     only the other end of the bus differs. The sim gets its file in
     share/gravsnake/config/params/, then the arguments; namespace:=/arm_a puts the arm in /arm_a.
     bench.launch.py is the same in Python; test/test_bringup.py checks both. -->
<launch>
  <arg name="namespace" default="" description="the arm's namespace, e.g. /arm_a (default: the root)"/>
  <arg name="dynamics" default="full" description="sim plant: full (MuJoCo) or reduced (the paper's model (10))"/>
  <arg name="robot_description" default="prototype" description="a description in config/ or a YAML path"/>
  <arg name="bus_interface" default="udp_multicast" description="python-can interface the sim and the hardware node share"/>
  <arg name="bus_channel" default="" description="the bus channel; empty: the robot description's"/>
  <arg name="autostart" default="false" description="configure and activate the hardware node at start-up: true for a bench that runs by itself"/>
  <arg name="wing_box" default="" description="the sequencer's wing box: a name in config/wing_boxes/, a YAML path, or none"/>

  <node pkg="gravsnake" exec="sim" name="sim" namespace="$(var namespace)" output="screen">
    <param from="$(find-pkg-share gravsnake)/config/params/sim.yaml"/>
    <param name="interface" value="canopen"/>
    <param name="bus_interface" value="$(var bus_interface)"/>
    <param name="bus_channel" value="$(var bus_channel)"/>
    <param name="robot_description" value="$(var robot_description)"/>
    <param name="dynamics" value="$(var dynamics)"/>
    <param name="mode" value="realtime"/>
    <remap from="/clock" to="clock"/>
  </node>
  <include file="$(find-pkg-share gravsnake)/launch/hardware.launch.xml">
    <arg name="namespace" value="$(var namespace)"/>
    <arg name="robot_description" value="$(var robot_description)"/>
    <arg name="bus_interface" value="$(var bus_interface)"/>
    <arg name="bus_channel" value="$(var bus_channel)"/>
    <arg name="autostart" value="$(var autostart)"/>
    <arg name="wing_box" value="$(var wing_box)"/>
  </include>
</launch>
