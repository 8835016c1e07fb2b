# Parameters of the hardware node (gravsnake_control/ros/hardware_node.py), with their
# defaults. `ros2 run gravsnake hardware --ros-args --params-file hardware.yaml`; the launch
# files give this file, then the launch arguments. Bring-up: docs/hardware.md.
# test/test_bringup.py checks that this file and the node's declarations agree.
/**:
  ros__parameters:
    # Robot description with a 'canopen:' section: a name in config/ or a YAML path. Read-only.
    robot_description: prototype
    # python-can interface: socketcan on a real bench (can0), udp_multicast for the emulated
    # bench. Read-only.
    bus_interface: udp_multicast
    # Bus channel ('' = the description's: the emulated bench's multicast group). Read-only.
    bus_channel: ""
    # Configure and activate at start-up (the emulated bench); a real bench steps through the
    # transitions by hand. Read-only.
    autostart: false
