"""Legendre-spline collocation: an `OcpDefinition` as a nonlinear program (NLP).

Decision variables z are the Legendre-spline coefficients of every state and
control, divided by the variable's scale, flattened as (variables, sections,
order + 1): the coefficient array of `exampc.logformat.ClosedLoopLog`.
Constraints g, with lbg <= g <= ubg, in this order:

1. initial state: x(0) = x0;
2. continuity: every variable joins in value (C0) between sections;
3. dynamics at the M Gauss-Legendre collocation points of every section;
4. hull rows: lower <= P^k <= upper for the hull points of every bounded
   variable, section and region (continuous-time bounds, linear in z),
   without the copies that continuity makes redundant;
5. path constraints >= 0 at the collocation points and the end of every section;
6. slacks >= 0, when the OCP has soft constraints;
7. fixed: the controls' coefficients above `OcpDefinition.control_orders`, held at 0
   by rows whose bounds are both 0. Eliminated with the equalities (1-3) instead, the
   SQP's reduced space loses those directions and its Hessian is made positive on the
   rest: on a converged lap of racing circuit 8 with both rates one order lower, that
   took 9.5 SQP iterations per step on average and 321 IPOPT rescues, against 4.1 and
   31 with these rows (not understood further).

Soft constraints (`OcpDefinition.soft_bounds`, `path_penalty`) add slack
variables after the coefficients in z: a soft variable's hull rows become
P^k + slack >= lower and P^k - slack <= upper (one slack per section and hull
region), the soft path constraints g + slack >= 0 (one slack per section,
shared by all of them), and the cost gains weight * slack (an exact penalty).

The running cost is integrated by (M + 1)-point Gauss-Legendre quadrature per
section. The NLP parameters are P = [x0, p].

Everything nonlinear in the NLP is a function of the variables' values at one
point of one section (a collocation, quadrature or path point, or the horizon's
end), and those values are linear in the section's coefficients. So the
Lagrangian Hessian is block-diagonal by section (`section_blocks`), and each
block is a sum over the section's points of the Hessian in the point's values,
spread by the basis row (`points`, `point_hessians`): what the SQP evaluates,
instead of differentiating the whole NLP twice.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from numpy.polynomial import legendre as npleg

from exampc.hull import hull_matrices
from exampc.nmpc.problem import OcpDefinition
from exampc.spline import basis_matrix, legendre_basis, shift_operator

# variable -> (lower, upper), each of shape (sections, regions), in the variable's units
RegionBounds = Mapping[str, tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True)
class Rows:
    """Where each constraint group sits in g (slices)."""

    initial: slice
    continuity: slice
    dynamics: slice
    hull: slice
    path: slice
    slack: slice
    fixed: slice


@dataclass(frozen=True)
class _Grid:
    """Where the sections are evaluated, as points tau of [-1, 1] and the Legendre basis
    rows there: collocation (c), quadrature (q, with weights) and path (g) points."""

    edges: np.ndarray  # section boundaries (s)
    h: np.ndarray  # section lengths (s)
    start: np.ndarray
    end: np.ndarray
    tau_c: np.ndarray
    b_c: np.ndarray
    d_c: np.ndarray  # the basis' first derivative in tau
    tau_q: np.ndarray
    w_q: np.ndarray
    b_q: np.ndarray
    tau_g: np.ndarray  # the collocation points and the section's end
    b_g: np.ndarray

    @classmethod
    def of(cls, lay) -> _Grid:
        tau_c, _ = npleg.leggauss(lay.order)
        tau_q, w_q = npleg.leggauss(lay.order + 1)
        tau_g = np.append(tau_c, 1.0)
        return cls(
            edges=lay.section_times,
            h=np.diff(lay.section_times),
            start=legendre_basis([-1.0], lay.order)[0],
            end=legendre_basis([1.0], lay.order)[0],
            tau_c=tau_c,
            b_c=legendre_basis(tau_c, lay.order),
            d_c=legendre_basis(tau_c, lay.order, 1),
            tau_q=tau_q,
            w_q=w_q,
            b_q=legendre_basis(tau_q, lay.order),
            tau_g=tau_g,
            b_g=legendre_basis(tau_g, lay.order),
        )


@dataclass(frozen=True)
class Point:
    """A point where the NLP is nonlinear: the values y of all variables (unscaled) at
    tau of section `section` are y_v = basis @ alpha[v, section] (alpha unscaled
    coefficients). terms: what the Lagrangian takes from there, each as (kind, where):
    ("dynamics", rows of g), ("path", rows of g), ("stage", weight), ("terminal", 1.0)."""

    section: int
    tau: float
    basis: np.ndarray
    t: float
    terms: tuple[tuple[str, slice | float], ...]


@dataclass
class _HullRows:
    """The hull rows being built: expressions, and per row its bounds (scaled), variable,
    region (section-major) and side (-1 / +1 a soft bound's lower / upper row, 0 hard)."""

    points: list = field(default_factory=list)
    lo: list = field(default_factory=list)
    hi: list = field(default_factory=list)
    var: list = field(default_factory=list)
    region: list = field(default_factory=list)
    side: list = field(default_factory=list)


class Transcription:
    """The NLP of one OCP definition: CasADi expressions, bounds and index maps."""

    def __init__(self, ocp: OcpDefinition):
        self.ocp = ocp
        lay = ocp.layout
        self.layout = lay
        self.nx, self.nu = len(ocp.states), len(ocp.controls)
        self.nv = self.nx + self.nu
        self.ns, self.m1 = lay.n_sections, lay.order + 1
        self.ncoef = self.nv * self.ns * self.m1
        self.np = len(ocp.parameters)
        self.scale = np.array([ocp.scale_of(v) for v in ocp.variables])
        self.x0 = ca.SX.sym("x0", self.nx)
        self.p = ca.SX.sym("p", self.np)
        self.n_path = 0
        if ocp.path_constraints is not None:
            probe = lay.section_times[0] + (npleg.leggauss(lay.order)[0][0] + 1.0) * 0.5 * (
                lay.section_times[1] - lay.section_times[0]
            )  # a collocation time: tasks may look their parameters up by it
            x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u", self.nu)
            self.n_path = int(ocp.path_constraints(x, u, self.p, probe).numel())
        self.n_regions = len(hull_matrices(lay))
        n_soft_bounds = len(ocp.soft_bounds) * self.ns * self.n_regions
        n_soft_path = self.ns if ocp.path_penalty > 0 and self.n_path else 0
        self.nslack = n_soft_bounds + n_soft_path
        self.nz = self.ncoef + self.nslack
        self.z = ca.SX.sym("z", self.nz)
        self._build()

    # -- helpers ---------------------------------------------------------------
    def _coefs(self, z) -> list[list[ca.SX]]:
        """Unscaled coefficient rows alpha[v][i] (M + 1 each) as CasADi column vectors."""
        out = []
        for v in range(self.nv):
            row = []
            for i in range(self.ns):
                k0 = (v * self.ns + i) * self.m1
                row.append(z[k0 : k0 + self.m1] * self.scale[v])
            out.append(row)
        return out

    def _eval(self, alpha, i: int, basis: np.ndarray) -> ca.SX:
        """Values of all variables on section i at one basis row (M + 1,)."""
        return ca.vertcat(*[ca.dot(ca.DM(basis), alpha[v][i]) for v in range(self.nv)])

    def _build(self) -> None:
        """g, f and the bounds of the NLP, group by group in the order of the module docstring."""
        alpha = self._coefs(self.z)
        grid = _Grid.of(self.layout)
        slack = self.z[self.ncoef :]
        self._point_terms = {}  # (section, tau) -> (basis, t, [(kind, local place)])
        dynamics, path, cost_terms = [], [], []
        for i in range(self.ns):
            dynamics += self._dynamics(alpha, grid, i)
            cost_terms += self._stage_cost(alpha, grid, i)
            if self.ocp.path_constraints is not None:
                rows, terms = self._path(alpha, grid, i, slack)
                path += rows
                cost_terms += terms
        cost_terms += self._terminal_cost(alpha, grid)
        hull, terms = self._hull(slack)
        cost_terms += terms
        cost = 0.0
        for term in cost_terms:  # added one by one, in this order: the same expression always
            cost += term
        groups = [self._initial(alpha, grid), self._continuity(alpha, grid)]
        fixed = ca.vertcat(*[self.z[k] for k in self.fixed_coefficients()])
        groups += [ca.vertcat(*dynamics), ca.vertcat(*hull.points), ca.vertcat(*path), slack, fixed]
        self._assemble(groups, cost, hull)
        self.points = self._resolve_points()

    def _note(self, i: int, grid: _Grid, tau: float, basis, kind: str, where) -> None:
        """Record a nonlinear term at tau of section i (rows local to their group)."""
        key = (i, float(tau))
        entry = self._point_terms.setdefault(key, (basis, self._time(grid, i, tau), []))
        entry[2].append((kind, where))

    def _resolve_points(self) -> tuple[Point, ...]:
        """The recorded points, with their rows placed in g."""
        offset = {"dynamics": self.rows.dynamics.start, "path": self.rows.path.start}
        points = []
        for (i, tau), (basis, t, terms) in self._point_terms.items():
            placed = []
            for kind, where in terms:
                if kind in offset:
                    start, size = where
                    where = slice(offset[kind] + start, offset[kind] + start + size)
                placed.append((kind, where))
            points.append(Point(i, tau, np.asarray(basis, float), t, tuple(placed)))
        del self._point_terms
        return tuple(points)

    def point_hessians(self, lam: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Y (nv x points) and, as one nv x (nv * points) matrix, the Hessian in y of each
        point's part of the Lagrangian f + lam' g (see `Point`), by the points' order."""
        ocp, nx = self.ocp, self.nx
        ys, blocks = [], []
        for point in self.points:
            y = ca.SX.sym(f"y{len(ys)}", self.nv)
            x, u = y[:nx], y[nx:]
            part = 0.0
            for kind, where in point.terms:
                if kind == "dynamics":
                    f = ocp.dynamics(x, u, self.p, point.t)
                    part -= ca.dot(lam[where], f / self.scale[:nx])
                elif kind == "path":
                    part += ca.dot(lam[where], ocp.path_constraints(x, u, self.p, point.t))
                elif kind == "stage":
                    part += where * ocp.stage_cost(x, u, self.p, point.t)
                else:
                    part += ocp.terminal_cost(x, self.p)
            ys.append(y)
            blocks.append(ca.hessian(part, y)[0])
        return ca.horzcat(*ys), ca.horzcat(*blocks)

    def _time(self, grid: _Grid, i: int, tau: float) -> float:
        """The time (s) of the point tau in [-1, 1] of section i."""
        return grid.edges[i] + (tau + 1.0) * 0.5 * grid.h[i]

    def fixed_coefficients(self) -> np.ndarray:
        """Places in z of the controls' coefficients above their `OcpDefinition.control_orders`."""
        coef = np.arange(self.ncoef).reshape(self.nv, self.ns, self.m1)
        places = [coef[self.ocp.variables.index(name), :, order + 1 :].ravel()
                  for name, order in self.ocp.control_orders.items()]  # fmt: skip
        return np.concatenate([np.zeros(0, int), *places])

    def _initial(self, alpha, grid: _Grid) -> ca.SX:
        """x(0) - x0, scaled: every state starts at the measured one."""
        initial = [ca.dot(ca.DM(grid.start), alpha[v][0]) / self.scale[v] for v in range(self.nx)]
        return ca.vertcat(*initial) - self.x0 / self.scale[: self.nx]

    def _continuity(self, alpha, grid: _Grid) -> ca.SX:
        """Every variable's end on a section minus its start on the next (C0), scaled."""
        rows = [
            (ca.dot(ca.DM(grid.end), alpha[v][i]) - ca.dot(ca.DM(grid.start), alpha[v][i + 1]))
            / self.scale[v]
            for i in range(self.ns - 1)
            for v in range(self.nv)
        ]
        return ca.vertcat(*rows)

    def _dynamics(self, alpha, grid: _Grid, i: int) -> list[ca.SX]:
        """dx/dt - f(x, u, p, t) at the collocation points of section i, scaled."""
        rows = []
        h = grid.h[i]
        for j in range(self.layout.order):
            local = ((i * self.layout.order) + j) * self.nx
            self._note(i, grid, grid.tau_c[j], grid.b_c[j], "dynamics", (local, self.nx))
            xu = self._eval(alpha, i, grid.b_c[j])
            x, u = xu[: self.nx], xu[self.nx :]
            rate = ca.vertcat(
                *[ca.dot(ca.DM(grid.d_c[j]), alpha[v][i]) * (2.0 / h) for v in range(self.nx)]
            )
            f = self.ocp.dynamics(x, u, self.p, self._time(grid, i, grid.tau_c[j]))
            rows.append((rate - f) / self.scale[: self.nx])
        return rows

    def _stage_cost(self, alpha, grid: _Grid, i: int) -> list[ca.SX]:
        """The running cost on section i, term by term of its Gauss-Legendre quadrature."""
        terms = []
        for q in range(self.layout.order + 1):
            xu = self._eval(alpha, i, grid.b_q[q])
            t = self._time(grid, i, grid.tau_q[q])
            stage = self.ocp.stage_cost(xu[: self.nx], xu[self.nx :], self.p, t)
            weight = 0.5 * grid.h[i] * grid.w_q[q]
            self._note(i, grid, grid.tau_q[q], grid.b_q[q], "stage", weight)
            terms.append(weight * stage)
        return terms

    def _path(self, alpha, grid: _Grid, i: int, slack) -> tuple[list[ca.SX], list]:
        """Path constraint rows (>= 0) at the collocation points and the end of section i,
        and the penalty of the section's slack when they are soft."""
        ocp, soft, terms = self.ocp, 0.0, []
        if ocp.path_penalty > 0:
            soft = slack[len(ocp.soft_bounds) * self.ns * self.n_regions + i]
            terms.append(ocp.path_penalty * soft)
        rows = []
        for j, tau in enumerate(grid.tau_g):
            local = (i * len(grid.tau_g) + j) * self.n_path
            self._note(i, grid, tau, grid.b_g[j], "path", (local, self.n_path))
            xu = self._eval(alpha, i, grid.b_g[j])
            t = self._time(grid, i, tau)
            rows.append(ocp.path_constraints(xu[: self.nx], xu[self.nx :], self.p, t) + soft)
        return rows, terms

    def _terminal_cost(self, alpha, grid: _Grid) -> list[ca.SX]:
        """The terminal cost at the horizon's end, if the OCP has one."""
        if self.ocp.terminal_cost is None:
            return []
        self._note(self.ns - 1, grid, 1.0, grid.end, "terminal", 1.0)
        xu_end = self._eval(alpha, self.ns - 1, grid.end)
        return [self.ocp.terminal_cost(xu_end[: self.nx], self.p)]

    def _hull(self, slack) -> tuple[_HullRows, list]:
        """Hull rows of every bounded variable, section and region, and the penalties of
        the soft ones' slacks."""
        ocp, hull, terms = self.ocp, _HullRows(), []
        soft_vars = list(ocp.soft_bounds)
        c = hull_matrices(self.layout)  # (K, M+1, M+1)
        n_regions = len(c)
        # The first hull point of a region is the last of the one before, and a section's
        # first is the previous section's last (C0): leave these copies out, as they make
        # the QP degenerate. A state's very first point is its fixed initial value.
        first_region = c[0]
        later_regions = c[1:, 1:].reshape(-1, self.m1)
        later = np.repeat(np.arange(1, n_regions), self.m1 - 1)
        for v, name in enumerate(ocp.variables):
            if name not in ocp.bounds:
                continue
            lo, hi = ocp.bounds[name]
            for i in range(self.ns):
                k0 = (v * self.ns + i) * self.m1
                keep_first = i == 0 and v >= self.nx
                rows = np.vstack([first_region if keep_first else first_region[1:], later_regions])
                points = ca.mtimes(ca.DM(rows), self.z[k0 : k0 + self.m1])
                first = np.zeros(len(first_region) - (0 if keep_first else 1), int)
                region = np.concatenate([first, later])  # of every kept hull point
                n = len(rows)
                if name in ocp.soft_bounds:
                    k0 = (soft_vars.index(name) * self.ns + i) * n_regions
                    soft = slack[(k0 + region).tolist()]
                    weight = ocp.soft_bounds[name] * self.scale[v]
                    terms.append(weight * ca.sum1(slack[k0 : k0 + n_regions]))
                    hull.points += [points + soft, points - soft]
                    sides = [np.full(n, -1), np.full(n, 1)]
                else:
                    hull.points.append(points)
                    sides = [np.zeros(n, int)]
                for side in sides:
                    hull.lo.append(np.full(n, lo / self.scale[v]))
                    hull.hi.append(np.full(n, hi / self.scale[v]))
                    hull.var.append(np.full(n, v))
                    hull.region.append(i * n_regions + region)
                    hull.side.append(side)
        return hull, terms

    def _assemble(self, groups: list[ca.SX], cost, hull: _HullRows) -> None:
        """g from its groups, f, and the constant parts of lbg <= g <= ubg."""
        sizes = np.cumsum([0, *[g.numel() for g in groups]])
        self.rows = Rows(*[slice(int(a), int(b)) for a, b in itertools.pairwise(sizes)])
        self.g = ca.vertcat(*groups)
        self.f = cost
        self.ng = int(sizes[-1])
        self._lbg = np.zeros(self.ng)
        self._ubg = np.zeros(self.ng)
        if hull.lo:
            self._lbg[self.rows.hull] = np.concatenate(hull.lo)
            self._ubg[self.rows.hull] = np.concatenate(hull.hi)
        for group in (self.rows.path, self.rows.slack):
            self._lbg[group] = 0.0
            self._ubg[group] = np.inf
        self._hull_var = np.concatenate(hull.var or [np.zeros(0)]).astype(int)
        self._hull_region = np.concatenate(hull.region or [np.zeros(0)]).astype(int)
        # -1: the lower row of a soft bound, +1: its upper row, 0: a hard (two-sided) row
        self._hull_side = np.concatenate(hull.side or [np.zeros(0)]).astype(int)
        # The rows widened to hold x0 (`constraint_bounds`): a hard state bound's, and a soft
        # one's in the first region
        self._hull_widened = (self._hull_var < self.nx) & (
            (self._hull_side == 0) | (self._hull_region == 0)
        )

    # -- numeric pieces --------------------------------------------------------
    @property
    def parameters(self) -> ca.SX:
        """The NLP parameter vector P = [x0, p]."""
        return ca.vertcat(self.x0, self.p)

    def objective_function(self) -> ca.Function:
        """(z, P) -> (objective, constraints g); common subexpressions merged."""
        return ca.Function("objective", [self.z, self.parameters], [self.f, self.g], {"cse": True})

    def lagrangian_function(self) -> ca.Function:
        """(z, P, lam) -> (objective, constraints g, the Lagrangian's gradient in z,
        grad f + J' lam: 0 at a solution with its multipliers); common subexpressions merged."""
        lam = ca.SX.sym("lam", self.ng)
        gradient = ca.gradient(self.f + ca.dot(lam, self.g), self.z)
        return ca.Function(
            "lagrangian", [self.z, self.parameters, lam], [self.f, self.g, gradient], {"cse": True}
        )

    def constraint_bounds(
        self, x0: np.ndarray, region_bounds: RegionBounds | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """lbg, ubg for the solve from x0.

        region_bounds: variable -> (lower, upper) arrays of shape (sections,
        regions) replacing that variable's bounds for this solve, region by region
        (for example a track width that changes along the horizon). A region's
        first hull point is its predecessor's last, bounded by the predecessor's bounds.
        State bounds are widened to hold x0 itself: a measured state slightly
        outside its bound (plant noise, mismatch) would make every plan infeasible. A soft
        bound is widened in the first region alone, where the plan starts from x0; beyond
        it the slack keeps the plan feasible and its penalty brings it back. (Widened over
        the whole horizon, a racing car 1 m past its width bound in a wide stretch was let
        keep that w into a narrow one ahead, and drove its centre off the track.)
        """
        lbg, ubg = self._lbg.copy(), self._ubg.copy()
        hull = self.rows.hull
        var = self._hull_var
        for name, (lo, hi) in (region_bounds or {}).items():
            v = self.ocp.variables.index(name)
            rows = np.flatnonzero(var == v)
            if rows.size == 0:
                raise ValueError(f"region bounds for {name!r}, which has no bounds in the OCP")
            region = self._hull_region[rows]
            lbg[hull.start + rows] = np.asarray(lo, dtype=float).ravel()[region] / self.scale[v]
            ubg[hull.start + rows] = np.asarray(hi, dtype=float).ravel()[region] / self.scale[v]
        widened = self._hull_widened
        x0s = np.zeros(len(var))
        x0s[widened] = np.asarray(x0)[var[widened]] / self.scale[var[widened]]
        lbg[hull] = np.where(widened, np.minimum(lbg[hull], x0s), lbg[hull])
        ubg[hull] = np.where(widened, np.maximum(ubg[hull], x0s), ubg[hull])
        lbg[hull] = np.where(self._hull_side > 0, -np.inf, lbg[hull])
        ubg[hull] = np.where(self._hull_side < 0, np.inf, ubg[hull])
        return lbg, ubg

    def section_blocks(self) -> list[np.ndarray]:
        """Indices of z on each section: the diagonal blocks of the Lagrangian Hessian."""
        v, j = np.meshgrid(np.arange(self.nv), np.arange(self.m1), indexing="ij")
        return [((v * self.ns + i) * self.m1 + j).ravel() for i in range(self.ns)]

    def to_coefs(self, z: np.ndarray) -> np.ndarray:
        """Scaled decision vector -> coefficients (variables, sections, order + 1)."""
        coefs = np.asarray(z)[: self.ncoef].reshape(self.nv, self.ns, self.m1)
        return coefs * self.scale[:, None, None]

    def from_coefs(self, coefs: np.ndarray) -> np.ndarray:
        """Coefficients (variables, sections, order + 1) -> scaled decision vector (slacks 0)."""
        coefs = np.asarray(coefs, dtype=float)
        want = (self.nv, self.ns, self.m1)
        if coefs.shape != want:
            raise ValueError(f"coefficient guess must have shape {want}, got {coefs.shape}")
        return np.concatenate([(coefs / self.scale[:, None, None]).ravel(), np.zeros(self.nslack)])

    def hold(self, x0: np.ndarray) -> np.ndarray:
        """Cold-start coefficients: states held at x0 (relative ones at 0), controls zero."""
        coefs = np.zeros((self.nv, self.ns, self.m1))
        coefs[: self.nx, :, 0] = np.asarray(x0)[:, None]
        return coefs

    def shift_operator(self, dt: float) -> np.ndarray:
        """Linear map of flattened per-variable coefficients: plan over [dt, T + dt]
        (`exampc.spline.shift_operator`)."""
        return shift_operator(self.layout, dt)

    def rezero(self, coefs: np.ndarray) -> np.ndarray:
        """Subtract each relative state's starting value, so the plan starts at 0 in it."""
        out = coefs.copy()
        b = basis_matrix(self.layout, np.array([0.0]))[0]
        for name in self.ocp.relative:
            v = self.ocp.states.index(name)
            out[v, :, 0] -= b @ coefs[v].ravel()
        return out
