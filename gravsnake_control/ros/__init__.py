"""The ROS 2 layer: thin nodes that translate messages to core calls and back
(``controller_node.py``, ``sequencer_node.py``, ``reach_node.py``, ``azimuth_action.py``), the
topic and action names, QoS and parameter helpers (``ros_util.py``), the 500 Hz path's CDR
(``cdr.py``), the recorder, and the client code the CLI and demo share (``session.py``).
Imports the core and everything below it; nothing here is imported by a lower layer.
"""
