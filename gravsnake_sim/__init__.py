"""gravsnake simulators: the plant behind the ROS sim node (pure Python, no rclpy).

* :class:`~gravsnake_sim.full.FullDynamics`: the whole arm in MuJoCo.
* :class:`~gravsnake_sim.reduced.ReducedDynamics`: the paper's reduced model (10).

Both implement :class:`~gravsnake_sim.plant.Plant`; see ``docs/simulator.md``.
"""

from .plant import Faults, Plant, PlantInputError

__all__ = ["Faults", "Plant", "PlantInputError", "FullDynamics", "ReducedDynamics", "mjcf_from_description"]


def __getattr__(name):  # lazy: importing the reduced plant does not load MuJoCo
    if name in ("FullDynamics", "mjcf_from_description"):
        from . import full

        return getattr(full, name)
    if name == "ReducedDynamics":
        from .reduced import ReducedDynamics

        return ReducedDynamics
    raise AttributeError(name)
