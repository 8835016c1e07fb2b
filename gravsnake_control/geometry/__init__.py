"""Plane geometry (``plane.py``: polygons, swept regions) and the wing box (``wing_box.py``: its
walls, the arm's footprint, clearances, the per-move sweep check). Pure Python; imports the
robot layer and the base modules (``units``, ``errors``), nothing above.
"""
