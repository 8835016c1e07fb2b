"""The ROS-free core the nodes wrap: the controller with every interlock (``controller.py``) and
its parts (``settings.py`` the one table of its parameters, ``link_goal.py`` a MoveLink goal,
``brakes.py``, ``azimuth.py`` the turn, ``schedule.py``, ``joint_states.py``, ``writers.py``),
admission in a worker process (``admission.py``), the deployment sequencer's state machine
(``sequencer.py``), identification (``identify.py``) and the reach planner (``reach.py``).
Never imports rclpy; imports laws, geometry, robot and the base modules.
"""
