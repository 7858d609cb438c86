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
6. slacks >= 0, when the OCP has soft constraints.

Soft constraints (`OcpDefinition.soft_bounds`, `path_penalty`) add slack
variables after the coefficients in z: a soft variable's hull rows become
P^k + slack >= lower and P^k - slack <= upper (one slack per section and hull
region), the soft path constraints g + slack >= 0 (one slack per section,
shared by all of them), and the cost gains weight * slack (an exact penalty).

The running cost is integrated by (M + 1)-point Gauss-Legendre quadrature per
section. The NLP parameters are P = [x0, p]. The Lagrangian Hessian is
block-diagonal by section, which the SQP exploits (`section_blocks`).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.polynomial import legendre as npleg

from exampc.hull import hull_matrices
from exampc.nmpc.problem import OcpDefinition
from exampc.spline import basis_matrix, fit_operator, legendre_basis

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
        ocp, lay = self.ocp, self.layout
        alpha = self._coefs(self.z)
        edges = lay.section_times
        h = np.diff(edges)
        start, end = legendre_basis([-1.0], lay.order)[0], legendre_basis([1.0], lay.order)[0]
        tau_c, _ = npleg.leggauss(lay.order)
        b_c = legendre_basis(tau_c, lay.order)
        d_c = legendre_basis(tau_c, lay.order, 1)
        tau_q, w_q = npleg.leggauss(lay.order + 1)
        b_q = legendre_basis(tau_q, lay.order)
        tau_g = np.append(tau_c, 1.0)
        b_g = legendre_basis(tau_g, lay.order)
        p = self.p
        slack = self.z[self.ncoef :]
        soft_vars = list(ocp.soft_bounds)
        path_slack0 = len(soft_vars) * self.ns * self.n_regions  # first path slack

        initial = [ca.dot(ca.DM(start), alpha[v][0]) / self.scale[v] for v in range(self.nx)]
        initial = ca.vertcat(*initial) - self.x0 / self.scale[: self.nx]
        continuity = [
            (ca.dot(ca.DM(end), alpha[v][i]) - ca.dot(ca.DM(start), alpha[v][i + 1]))
            / self.scale[v]
            for i in range(self.ns - 1)
            for v in range(self.nv)
        ]
        dynamics, path, cost = [], [], 0.0
        for i in range(self.ns):
            for j in range(lay.order):
                t = edges[i] + (tau_c[j] + 1.0) * 0.5 * h[i]
                xu = self._eval(alpha, i, b_c[j])
                x, u = xu[: self.nx], xu[self.nx :]
                rate = ca.vertcat(
                    *[ca.dot(ca.DM(d_c[j]), alpha[v][i]) * (2.0 / h[i]) for v in range(self.nx)]
                )
                f = ocp.dynamics(x, u, p, t)
                dynamics.append((rate - f) / self.scale[: self.nx])
            for q in range(lay.order + 1):
                t = edges[i] + (tau_q[q] + 1.0) * 0.5 * h[i]
                xu = self._eval(alpha, i, b_q[q])
                cost += 0.5 * h[i] * w_q[q] * ocp.stage_cost(xu[: self.nx], xu[self.nx :], p, t)
            if ocp.path_constraints is not None:
                soft = 0.0
                if ocp.path_penalty > 0:
                    soft = slack[path_slack0 + i]
                    cost += ocp.path_penalty * soft
                for j, tau in enumerate(tau_g):
                    t = edges[i] + (tau + 1.0) * 0.5 * h[i]
                    xu = self._eval(alpha, i, b_g[j])
                    path.append(ocp.path_constraints(xu[: self.nx], xu[self.nx :], p, t) + soft)
        if ocp.terminal_cost is not None:
            xu_end = self._eval(alpha, self.ns - 1, end)
            cost += ocp.terminal_cost(xu_end[: self.nx], p)

        hull, hull_lo, hull_hi, hull_var, hull_region, hull_side = [], [], [], [], [], []
        c = hull_matrices(lay)  # (K, M+1, M+1)
        # The first hull point of a region is the last of the one before, and a section's
        # first is the previous section's last (C0): leave these copies out, as they make
        # the QP degenerate. A state's very first point is its fixed initial value.
        first_region = c[0]
        later_regions = c[1:, 1:].reshape(-1, self.m1)
        for v, name in enumerate(ocp.variables):
            if name not in ocp.bounds:
                continue
            lo, hi = ocp.bounds[name]
            for i in range(self.ns):
                k0 = (v * self.ns + i) * self.m1
                keep_first = i == 0 and v >= self.nx
                rows = np.vstack([first_region if keep_first else first_region[1:], later_regions])
                points = ca.mtimes(ca.DM(rows), self.z[k0 : k0 + self.m1])
                n_regions = len(c)  # region (section-major) of every kept hull point
                first = np.zeros(len(first_region) - (0 if keep_first else 1), int)
                later = np.repeat(np.arange(1, n_regions), self.m1 - 1)
                region = np.concatenate([first, later])
                n = len(rows)
                if name in ocp.soft_bounds:
                    k0 = (soft_vars.index(name) * self.ns + i) * n_regions
                    soft = slack[(k0 + region).tolist()]
                    weight = ocp.soft_bounds[name] * self.scale[v]
                    cost += weight * ca.sum1(slack[k0 : k0 + n_regions])
                    hull += [points + soft, points - soft]
                    sides = [np.full(n, -1), np.full(n, 1)]
                else:
                    hull.append(points)
                    sides = [np.zeros(n, int)]
                for side in sides:
                    hull_lo.append(np.full(n, lo / self.scale[v]))
                    hull_hi.append(np.full(n, hi / self.scale[v]))
                    hull_var.append(np.full(n, v))
                    hull_region.append(i * n_regions + region)
                    hull_side.append(side)
        groups = [initial, ca.vertcat(*continuity), ca.vertcat(*dynamics), ca.vertcat(*hull)]
        groups += [ca.vertcat(*path), slack]
        sizes = np.cumsum([0, *[g.numel() for g in groups]])
        self.rows = Rows(*[slice(int(a), int(b)) for a, b in itertools.pairwise(sizes)])
        self.g = ca.vertcat(*groups)
        self.f = cost
        self.ng = int(sizes[-1])
        self._lbg = np.zeros(self.ng)
        self._ubg = np.zeros(self.ng)
        if hull_lo:
            self._lbg[self.rows.hull] = np.concatenate(hull_lo)
            self._ubg[self.rows.hull] = np.concatenate(hull_hi)
        for group in (self.rows.path, self.rows.slack):
            self._lbg[group] = 0.0
            self._ubg[group] = np.inf
        self._hull_var = np.concatenate(hull_var or [np.zeros(0)]).astype(int)
        self._hull_region = np.concatenate(hull_region or [np.zeros(0)]).astype(int)
        # -1: the lower row of a soft bound, +1: its upper row, 0: a hard (two-sided) row
        self._hull_side = np.concatenate(hull_side or [np.zeros(0)]).astype(int)

    # -- numeric pieces --------------------------------------------------------
    @property
    def parameters(self) -> ca.SX:
        """The NLP parameter vector P = [x0, p]."""
        return ca.vertcat(self.x0, self.p)

    def constraint_bounds(
        self, x0: np.ndarray, region_bounds: RegionBounds | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """lbg, ubg for the solve from x0.

        region_bounds: variable -> (lower, upper) arrays of shape (sections,
        regions) replacing that variable's bounds for this solve, region by region
        (for example a track width that changes along the horizon). A region's
        first hull point is its predecessor's last, bounded by the predecessor's bounds.
        State bounds are widened to hold x0 itself: a measured state slightly
        outside its bound (plant noise, mismatch) would make every plan infeasible.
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
        is_state = var < self.nx
        x0s = np.zeros(len(var))
        x0s[is_state] = np.asarray(x0)[var[is_state]] / self.scale[var[is_state]]
        lbg[hull] = np.where(is_state, np.minimum(lbg[hull], x0s), lbg[hull])
        ubg[hull] = np.where(is_state, np.maximum(ubg[hull], x0s), ubg[hull])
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
        """Linear map of flattened per-variable coefficients: plan over [dt, T + dt].

        Beyond T the plan holds its end value. Least-squares fit with C0 continuity
        on a dense grid, so the shifted plan is again a valid spline.
        """
        lay = self.layout
        t = np.linspace(0.0, lay.horizon, 40 * self.ns * self.m1)
        moved = basis_matrix(lay, np.minimum(t + dt, lay.horizon))
        return fit_operator(lay, t, continuity=0) @ moved

    def rezero(self, coefs: np.ndarray) -> np.ndarray:
        """Subtract each relative state's starting value, so the plan starts at 0 in it."""
        out = coefs.copy()
        b = basis_matrix(self.layout, np.array([0.0]))[0]
        for name in self.ocp.relative:
            v = self.ocp.states.index(name)
            out[v, :, 0] -= b @ coefs[v].ravel()
        return out
