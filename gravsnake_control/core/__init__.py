"""The ROS-free core the nodes wrap: the controller with every interlock (``controller.py``),
the azimuth turn, admission (``admission.py``: in a worker process), the deployment
sequencer's state machine (``sequencer.py``), identification (``identify.py``) and the reach
planner (``reach.py``). Never imports rclpy; imports laws, geometry, robot and the base modules.
"""
