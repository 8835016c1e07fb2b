cmake_minimum_required(VERSION 3.16)
project(gravsnake_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TiltSetpoint.msg"
  "msg/Brakes.msg"
  "msg/Outcome.msg"
  "msg/LinkReport.msg"
  "msg/AzimuthSetpoint.msg"
  "action/MoveLink.action"
  "action/DeployLink.action"
  "action/Deploy.action"
  "action/SetBrakes.action"
  "action/Identify.action"
  "action/Reach.action"
  "action/RotateAzimuth.action"
  "action/Home.action"
  "srv/PrepareMove.srv"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
