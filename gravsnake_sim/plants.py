"""The plant of a name: ``full`` (MuJoCo, the whole arm) or ``reduced`` (the paper's model (10))."""

from __future__ import annotations

from gravsnake_sim.plant import Faults


def make_plant(dynamics: str, desc, dt: float, q0, seed: int, faults: Faults | None = None):
    """The plant for ``dynamics`` (``full`` or ``reduced``)."""
    faults = faults if faults is not None else Faults()
    if dynamics == "full":
        from gravsnake_sim.full import FullDynamics
        return FullDynamics(desc, dt=dt, q0=q0, seed=seed, faults=faults)
    if dynamics == "reduced":
        from gravsnake_sim.reduced import ReducedDynamics
        return ReducedDynamics(desc, dt=dt, q0=q0, seed=seed, faults=faults)
    raise ValueError(f"dynamics must be 'full' or 'reduced', not '{dynamics}'")
