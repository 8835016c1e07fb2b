"""The robot: its description (``config/<name>.yaml``), calibration files, URDF, and the
rigid-body model every other model is generated from (``model.py``: dynamics, the reduced
parameters A and alpha, kinematics). Pure Python (numpy); imports only ``gravsnake_control.units``
and ``gravsnake_control.errors`` of ours, so everything else may build on it.
"""
