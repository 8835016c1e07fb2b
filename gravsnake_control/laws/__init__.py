"""The control laws, pure Python: the paper's desired tilt (11) and (22) (``law.py``), V and the
Lyapunov certificate (``lyapunov.py``), admission and the paper law's move (``move.py``), the
precise law (``precise.py``) and the fast law (``fast.py``), and below, the one registry of laws.
Imports the robot layer and the base modules, nothing above (no simulator, no ROS).
"""
