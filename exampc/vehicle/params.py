"""Vehicle parameter sets, in SI units.

Two vehicles: a small two-seat electric prototype for automated valet parking
(AVP, at most 20 km/h) and a single-seat race car (up to about 330 km/h, with
downforce). The NMPC's prediction model and the plant read the same set; the
plant adds its own mismatch on top (see `exampc.vehicle.plant`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

GRAVITY = 9.81  # m/s^2


@dataclass(frozen=True)
class VehicleParams:
    """One vehicle.

    Geometry (m): lf, lr (center of gravity to front / rear axle), cg_height,
    length, width. Inertia: mass (kg), yaw_inertia (kg m^2).
    Tires: mu (-), Pacejka lateral B, C, E (-); the peak force is mu * Fz.
    Powertrain: drive_force (N, peak at the wheels), power (W, caps the drive
    force at speed), brake_force (N, at t_r = -1), brake_front (share of the
    brake force on the front axle, -).
    Resistances: drag (0.5 rho Cd A, kg/m), downforce (0.5 rho Cl A, kg/m),
    downforce_front (share on the front axle, -), rolling (coefficient, -).
    Actuators: max_steer (rad), max_steer_rate (rad/s), max_throttle_rate
    (1/s), steer_lag and drive_lag (first-order time constants, s).
    Speed range: max_speed (m/s); the model blends from kinematic to dynamic
    around blend_speed (m/s) over blend_width (m/s); stop_speed (m/s) is the
    speed scale under which brakes and rolling resistance fade, so that a
    stopped car stays stopped instead of rolling backwards.
    """

    name: str
    mass: float
    yaw_inertia: float
    lf: float
    lr: float
    cg_height: float
    length: float
    width: float
    mu: float
    pacejka_b: float
    pacejka_c: float
    pacejka_e: float
    drive_force: float
    power: float
    brake_force: float
    brake_front: float
    drag: float
    downforce: float
    downforce_front: float
    rolling: float
    max_steer: float
    max_steer_rate: float
    max_throttle_rate: float
    steer_lag: float
    drive_lag: float
    max_speed: float
    blend_speed: float
    blend_width: float
    stop_speed: float

    @property
    def wheelbase(self) -> float:
        """lf + lr (m)."""
        return self.lf + self.lr

    def actuator_bounds(self) -> dict[str, tuple[float, float]]:
        """The NMPC's box bounds that the actuators set: delta (rad), t_r, and their rates."""
        return {
            "delta": (-self.max_steer, self.max_steer),
            "t_r": (-1.0, 1.0),
            "steer_rate": (-self.max_steer_rate, self.max_steer_rate),
            "throttle_rate": (-self.max_throttle_rate, self.max_throttle_rate),
        }

    def to_dict(self) -> dict:
        return asdict(self)


# A SimRod-like two-seat electric prototype; AVP only, so a modest powertrain.
AVP_PROTOTYPE = VehicleParams(
    name="avp-prototype",
    mass=850.0,
    yaw_inertia=950.0,
    lf=1.05,
    lr=1.25,
    cg_height=0.45,
    length=3.6,
    width=1.6,
    mu=0.9,
    pacejka_b=9.0,
    pacejka_c=1.35,
    pacejka_e=0.1,
    drive_force=2500.0,
    power=15_000.0,
    brake_force=5000.0,
    brake_front=0.6,
    drag=0.45,
    downforce=0.0,
    downforce_front=0.5,
    rolling=0.015,
    max_steer=0.6,
    max_steer_rate=0.8,
    max_throttle_rate=2.0,
    steer_lag=0.08,
    drive_lag=0.12,
    max_speed=20.0 / 3.6,
    blend_speed=1.5,
    blend_width=0.3,
    stop_speed=0.3,
)

# A single-seat race car: ~750 kg with driver, ~700 kW (330 km/h flat out), downforce
# ~2.5 g at top speed, aero balance 40 % front so that it understeers at speed.
RACE_CAR = VehicleParams(
    name="race-car",
    mass=750.0,
    yaw_inertia=1100.0,
    lf=1.7,
    lr=1.3,
    cg_height=0.3,
    length=5.0,
    width=1.9,
    mu=1.6,
    pacejka_b=12.0,
    pacejka_c=1.4,
    pacejka_e=0.2,
    drive_force=9000.0,
    power=700_000.0,
    brake_force=30_000.0,
    brake_front=0.6,
    drag=0.62,
    downforce=1.9,
    downforce_front=0.40,
    rolling=0.012,
    max_steer=0.3,
    max_steer_rate=1.0,
    max_throttle_rate=8.0,
    steer_lag=0.04,
    drive_lag=0.06,
    max_speed=330.0 / 3.6,
    blend_speed=3.0,
    blend_width=1.0,
    stop_speed=0.3,
)
