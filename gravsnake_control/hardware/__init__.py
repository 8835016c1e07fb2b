"""The hardware layer: the arm's CANopen bus, without ROS.

``objects`` (the object dictionary both ends share), ``eds`` (the devices' data sheets from
the description), ``master`` (configure, start, the cyclic exchange, the safety chain, homing).
May import robot, units and errors; ``ros/hardware_node.py`` is its ROS face.
"""
