"""An optimal control problem (OCP), stated independently of how it is transcribed.

The NMPC is generic: a vehicle task (valet parking, racing, ...) is one
`OcpDefinition`: the model, the cost, the constraints, the Legendre-spline
layout, the parameters the task passes in at every solve, and the scales of
the variables. `exampc.nmpc.transcription` turns it into a nonlinear program.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import casadi as ca

from exampc.spline import SplineLayout

# (x, u, p, t) -> CasADi expression; t is the prediction time in s from the solve.
StageFunction = Callable[[ca.SX, ca.SX, ca.SX, ca.SX], ca.SX]


class ProblemError(ValueError):
    """An OCP definition whose names, bounds or scales do not fit together."""


@dataclass(frozen=True)
class OcpDefinition:
    """The OCP min int_0^T stage_cost dt + terminal_cost over Legendre-spline trajectories.

    states, controls: variable names, in the order of the model's vectors.
    parameters: names of the parameter vector p handed in at every solve (path
    curvature samples, references, obstacles, tuning weights, ...).
    dynamics(x, u, p, t) -> dx/dt. stage_cost(x, u, p, t) -> scalar.
    terminal_cost(x_T, p) -> scalar, or None.
    path_constraints(x, u, p, t) -> vector g with g >= 0 required (for example
    control barrier functions), or None; enforced at the collocation points and
    section ends.
    bounds: variable -> (lower, upper), enforced in continuous time on the hull
    points; unbounded variables are left out.
    scale: variable -> typical magnitude; the solver works on coefficients
    divided by it. Missing variables have scale 1.
    relative: states measured from their current value at every solve (for
    example the progress s), so a plan always starts at 0 in them.
    soft_bounds: bounded variable -> weight of its violation (per unit of the
    variable and hull region) in an exact L1 penalty: one slack per section and
    region, so a plan exists even where the bound cannot be met (a weight above
    the bound's multiplier keeps the hard solution whenever there is one).
    path_penalty: the same for the path constraints (per unit of g, one slack
    per section shared by all of them, so g should be of order 1); 0 keeps them hard.
    control_orders: control -> its Legendre order on each section, below the layout's
    (a control left out has the layout's), its coefficients above it held at 0. The
    dynamics see a control at the M collocation points alone, which fix M of its M + 1
    coefficients; what the last does shows only between them (the quadrature, the path
    points), where the plan is off its dynamics, and one control period on, where the
    shifted plan starts (the README's "Racing" has what it did there).
    """

    states: tuple[str, ...]
    controls: tuple[str, ...]
    parameters: tuple[str, ...]
    dynamics: StageFunction
    stage_cost: StageFunction
    layout: SplineLayout
    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)
    scale: Mapping[str, float] = field(default_factory=dict)
    terminal_cost: Callable[[ca.SX, ca.SX], ca.SX] | None = None
    path_constraints: StageFunction | None = None
    relative: tuple[str, ...] = ()
    soft_bounds: Mapping[str, float] = field(default_factory=dict)
    path_penalty: float = 0.0
    control_orders: Mapping[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        known = set(self.variables)
        for what, names in (("bounds", self.bounds), ("scale", self.scale)):
            unknown = set(names) - known
            if unknown:
                raise ProblemError(f"{what} name unknown variables {sorted(unknown)}")
        if set(self.relative) - set(self.states):
            raise ProblemError(f"relative must name states, got {self.relative}")
        for name, (lo, hi) in self.bounds.items():
            if lo > hi:
                raise ProblemError(f"bound of {name}: lower {lo} exceeds upper {hi}")
        if any(v <= 0 for v in self.scale.values()):
            raise ProblemError("every scale must be positive")
        if set(self.soft_bounds) - set(self.bounds):
            raise ProblemError(f"soft_bounds must name bounded variables, got {self.soft_bounds}")
        if any(v <= 0 for v in self.soft_bounds.values()) or self.path_penalty < 0:
            raise ProblemError("penalty weights must be positive")
        if set(self.control_orders) - set(self.controls):
            raise ProblemError(f"control_orders must name controls, got {self.control_orders}")
        for name, order in self.control_orders.items():
            if not 0 <= order < self.layout.order:
                raise ProblemError(
                    f"control_orders: {name}'s order must be in [0, {self.layout.order - 1}]"
                    f" (below the layout's), got {order}"
                )

    @property
    def variables(self) -> tuple[str, ...]:
        """States then controls: the variable axis of the coefficient arrays."""
        return (*self.states, *self.controls)

    def scale_of(self, name: str) -> float:
        return float(self.scale.get(name, 1.0))
