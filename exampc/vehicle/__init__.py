"""Vehicle models: the NMPC's prediction model, the richer plant, and parameter sets.

- `exampc.vehicle.params`: `VehicleParams`, `AVP_PROTOTYPE`, `RACE_CAR` (SI units).
- `exampc.vehicle.model`: fused kinematic/dynamic bicycle in the path frame
  (states `STATES`, controls `CONTROLS`), as CasADi expressions.
- `exampc.vehicle.plant`: `Plant`, the simulated vehicle in the world frame with
  combined-slip tires, load transfer, actuator lag and limits, optional noise.
"""

from exampc.vehicle.model import CONTROLS, STATES, path_dynamics
from exampc.vehicle.params import AVP_PROTOTYPE, RACE_CAR, VehicleParams
from exampc.vehicle.plant import Plant, PlantState

__all__ = [
    "AVP_PROTOTYPE",
    "CONTROLS",
    "RACE_CAR",
    "STATES",
    "Plant",
    "PlantState",
    "VehicleParams",
    "path_dynamics",
]
