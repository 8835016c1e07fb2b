<?xml version="1.0"?>
<!-- The arm on its CANopen bus: `ros2 launch gravsnake hardware.launch.xml bus_interface:=socketcan`.
     The hardware node drives the bus; the controller and the sequencer run on the wall clock.
     Each node gets its file in share/gravsnake/config/params/, then the arguments.
     namespace:=/arm_a puts the arm in /arm_a; every node remaps /clock to the relative clock,
     as gravsnake.launch.xml does. bench.launch.xml includes this file.
     hardware.launch.py is the same in Python; test/test_bringup.py checks both. -->
<launch>
  <arg name="namespace" default="" description="the arm's namespace, e.g. /arm_a (default: the root)"/>
  <arg name="robot_description" default="prototype" description="a description in config/ or a YAML path"/>
  <arg name="bus_interface" default="udp_multicast" description="python-can interface: socketcan on a real bus, udp_multicast for the emulated bench"/>
  <arg name="bus_channel" default="" description="the bus channel (e.g. can0); empty: the robot description's"/>
  <arg name="autostart" default="false" description="configure and activate the hardware node at start-up (the emulated bench); false: by hand (ros2 lifecycle set)"/>
  <arg name="wing_box" default="" description="the sequencer's wing box: a name in config/wing_boxes/, a YAML path, or none"/>

  <node pkg="gravsnake" exec="hardware" name="hardware" namespace="$(var namespace)" output="screen">
    <param from="$(find-pkg-share gravsnake)/config/params/hardware.yaml"/>
    <param name="robot_description" value="$(var robot_description)"/>
    <param name="bus_interface" value="$(var bus_interface)"/>
    <param name="bus_channel" value="$(var bus_channel)"/>
    <param name="autostart" value="$(var autostart)"/>
    <remap from="/clock" to="clock"/>
  </node>
  <node pkg="gravsnake" exec="controller" name="controller" namespace="$(var namespace)" output="screen">
    <param from="$(find-pkg-share gravsnake)/config/params/controller.yaml"/>
    <param name="robot_description" value="$(var robot_description)"/>
    <param name="use_sim_time" value="false"/>
    <remap from="/clock" to="clock"/>
  </node>
  <node pkg="gravsnake" exec="sequencer" name="sequencer" namespace="$(var namespace)" output="screen">
    <param from="$(find-pkg-share gravsnake)/config/params/sequencer.yaml"/>
    <param name="robot_description" value="$(var robot_description)"/>
    <param name="use_sim_time" value="false"/>
    <param name="wing_box" value="$(var wing_box)"/>
    <remap from="/clock" to="clock"/>
  </node>
</launch>
