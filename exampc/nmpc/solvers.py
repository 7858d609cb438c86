"""NLP solvers behind one interface: `solve(z, lam, P, lbg, ubg) -> SolverResult`.

- `Sqp`: a hand-written reduced-space SQP with a QP backend. Each iteration
  linearizes the constraints, eliminates the equalities (initial state,
  continuity, collocation) through a null-space basis of their Jacobian, and
  solves the small dense QP left in the remaining degrees of freedom (26 for
  the AVP layout instead of 150). The exact Lagrangian Hessian is projected
  onto that null space, where its eigenvalues are made positive (absolute values,
  at least `hessian_floor`): the full-space Hessian is strongly indefinite even
  at a solution (eigenvalues near -200 on the valet-parking problem), so
  clipping it there destroys the curvature and the SQP converges only linearly;
  the reduced Hessian is positive definite near a solution and full steps
  converge quadratically. Away from one, a negative eigenvalue keeps its
  magnitude: clipped to the floor instead, the step along it ran to the bounds
  (AVP, 3 runs of 20 s: 19 failed steps of 1200 clipped, 3 mirrored).
  QP backends: `OsqpQp` (ADMM, the paper's QP solver, through the `osqp`
  package: set up once, then updated and warm-started), `DaqpQp` (DAQP, a dual
  active-set QP, through the `daqp` package) and `ConicQp` (an active-set QP
  shipped in CasADi's wheel: qpOASES, hot-started, or DAQP).
  The equalities are eliminated section by section (`Elimination`), and the
  products with the null-space basis use the sparse Jacobian and Hessian.
  Converged when the last step was under tol_step or, after two contracting full
  steps, the error they leave is estimated under it (`_converged`), or, with
  `tol_cost`, when the QP's step would gain less than that share of the cost (from a
  point that holds the constraints, or once `settle` has moved it onto them).
- `Ipopt`: CasADi's IPOPT interior-point solver, warm-started.

All work on the scaled decision vector of a `Transcription`; z and lam are the
starting primal and constraint-multiplier guesses.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import ClassVar, NamedTuple

import casadi as ca
import numpy as np
import osqp
import scipy.linalg as sla
import scipy.sparse as sp

from exampc.logformat import SolveStatus
from exampc.nmpc.codegen import compiled
from exampc.nmpc.transcription import Transcription

# What a time budget is counted in: "wall" time, as on a real-time target with a core of
# its own, or the solving thread's "cpu" time, which machine load does not inflate (on a
# shared machine, simulated runs then do not depend on what else runs beside them).
CLOCKS = {"wall": time.perf_counter, "cpu": time.thread_time}

# Scaled units: 0.05 of a variable's scale (0.15 m of w). The racing lap with two iterations
# per step left the track by 1.2 m at 0.3 and 0.1 m at 0.1, and touched its edge at 0.05.
RTI_TOL_FEAS = 0.05
# A small step is trusted while the steps contract at least this much (near a solution full
# steps converge superlinearly); one that does not is checked on the merit function.
CONTRACTION = 0.5
# After a step cut below a quarter by the merit safeguard, the reduced Hessian's eigenvalues
# gain DAMPING (scaled units), ten times more after each such step, a tenth after a full
# one: shorter steps where the quadratic model has stopped describing the problem (AVP,
# 14 runs of 20 s of three seeds: 12 -> 6 failed steps of 5600).
DAMPING = 1e-2
# An inequality is active (for the convexification of the reduced Hessian) when its
# multiplier is over this share of the largest (at least 1).
ACTIVE = 1e-6
# The longest move (largest entry, scaled) of the start's projection (`Sqp.project_start`):
# on the recorded laps of circuits 3 and 8 (4000 steps) the moves that helped were at most
# 0.36 long; at a lap's start, 12 off, one of 1.06 led the solve astray.
PROJECTION_REACH = 0.5
# A frozen iteration (`Sqp.frozen`) follows a trusted step only when that moved the
# multipliers by at most this share of the largest (at least 1): the Lagrangian Hessian moves
# with them. Under 1 %, the frozen QP's step was 5-8 % (median) from the fresh one's at the
# same point (recorded AVP and racing steps); over it, on racing, 50-400 %.
FROZEN_MULTIPLIERS = 0.01
# The outcomes of an accepted solve: what `_finish` leaves so ended within tol_feas of the
# constraints.
ACCEPTED = (SolveStatus.SOLVED, SolveStatus.ITERATION_LIMIT)
# A row the QP was not given (`Sqp.screen`) that its solution breaks by more than this
# joins it: DAQP's own primal tolerance.
SCREEN_TOL = 1e-6
# What a stopped solve (`Sqp.real_time`, `Sqp.within`) sets, whatever the SQP's own
# settings: it is accepted within RTI_TOL_FEAS, and its steps must end near the constraints
# (see each field of `Sqp` for what its converged setting did to stopped solves).
STOPPED = {"tol_feas": RTI_TOL_FEAS, "funnel": None, "row_penalties": False, "convexify": True}


@dataclass(frozen=True)
class SolverResult:
    """Outcome of one NLP solve. z, lam: final iterates; cost: objective at z;
    violation: largest constraint violation at z (scaled units); restored: z is the
    stopped solve's last iterate moved onto the equalities (`Sqp.restore`), a plan that
    holds the dynamics with controls the SQP had not finished with."""

    z: np.ndarray
    lam: np.ndarray
    status: SolveStatus
    sqp_iter: int
    qp_iter: int
    cost: float
    violation: float
    restored: bool = False


def violation(g: np.ndarray, lbg: np.ndarray, ubg: np.ndarray) -> float:
    """Largest bound violation of g (0 when feasible, inf when g is not finite)."""
    if not np.isfinite(g).all():
        return np.inf
    if not len(g):
        return 0.0
    # Both sides in one array (half the time of two reductions, for the SQP's several calls
    # an iteration); a row without a bound gives -inf on that side.
    return max(float(np.maximum(lbg - g, g - ubg).max()), 0.0)


class NlpFunctions:
    """The CasADi functions an SQP needs, evaluated numerically, from one transcription.

    The Lagrangian Hessian is not CasADi's Hessian of the whole NLP: it is assembled
    block by block (one dense block per section, `Transcription.section_blocks`) from the
    Hessians of each point's part of the Lagrangian in the point's values
    (`Transcription.point_hessians`), spread by the points' basis rows with one matrix
    product. On the AVP problem the step and the points' Hessians are 41k + 30k
    instructions to evaluate, against 157k with CasADi's Hessian of the whole NLP.
    """

    def __init__(self, tr: Transcription, codegen: bool = False):
        z, par = tr.z, tr.parameters
        lam = ca.SX.sym("lam", tr.ng)
        jac = ca.jacobian(tr.g, z)
        y, point_hess = tr.point_hessians(lam)
        # Common subexpressions merged (the points' Hessians repeat many).
        cse = {"cse": True}
        step = ca.Function("sqp_step", [z, par], [tr.f, ca.gradient(tr.f, z), tr.g, jac], cse)
        hessians = ca.Function("point_hessians", [y, par, lam], [point_hess], cse)
        objective = tr.objective_function()
        if codegen:
            step, hessians, objective = compiled(step, hessians, objective)
        # The Jacobian as nonzeros: dense, only its equality rows are needed (a quarter of
        # it on racing; its whole dense matrix, 650 kB there, was most of the step's memory).
        self._step, self._objective = DenseCall(step, nonzeros=(3,)), DenseCall(objective)
        self._hessians = DenseCall(hessians)
        self.nz, self.ng = tr.nz, tr.ng
        self._hessian = _SectionHessian(tr)
        self.n_eq = tr.rows.dynamics.stop  # initial, continuity and collocation rows
        # The equalities fix every state coefficient and, through continuity, each
        # control's offset on sections 1.. : those are the dependent variables.
        coef = np.arange(tr.ncoef).reshape(tr.nv, tr.ns, tr.m1)  # the slacks are free
        dependent = np.concatenate([coef[: tr.nx].ravel(), coef[tr.nx :, 1:, 0].ravel()])
        self.dependent = np.sort(dependent)
        self.free = np.setdiff1d(np.arange(tr.nz), self.dependent)
        if len(self.dependent) != self.n_eq:
            raise ValueError(
                f"{self.n_eq} equality rows but {len(self.dependent)} dependent coefficients"
            )
        pattern = np.zeros((tr.ng, tr.nz), bool)
        rows, cols = jac.sparsity().get_triplet()
        pattern[rows, cols] = True
        # What `projection` moves: the coefficients in an equality, but those held at 0
        movable = pattern[: self.n_eq].any(axis=0)
        movable[tr.fixed_coefficients()] = False
        self.movable = np.flatnonzero(movable)
        section = (np.arange(tr.nz) // tr.m1) % tr.ns  # of every coefficient
        self.elimination = Elimination(pattern[: self.n_eq], self.dependent, section)
        # Free variables in an equality (control coefficients) and the others (slacks),
        # whose columns of the null-space basis are unit vectors.
        in_equality = pattern[: self.n_eq, self.free].any(axis=0)
        self.coupled, self.coupled_columns = self.free[in_equality], np.flatnonzero(in_equality)
        self.null_template = np.zeros((tr.nz, len(self.free)))
        uncoupled = np.flatnonzero(~in_equality)
        self.null_template[self.free[uncoupled], uncoupled] = 1.0
        width, cc = len(self.free), self.coupled_columns
        self.null_places = [(rows[:, None] * width + cc[None, :]).ravel() for rows in
                            (self.dependent, self.coupled)]  # fmt: skip
        # The inequality rows of the Jacobian by rows: their places in its nonzeros (CCS).
        colind, row = (np.asarray(a) for a in jac.sparsity().get_ccs())
        col = np.repeat(np.arange(tr.nz), np.diff(colind))
        places = np.flatnonzero(row >= self.n_eq)
        places = places[np.lexsort((col[places], row[places]))]
        counts = np.bincount(row[places] - self.n_eq, minlength=tr.ng - self.n_eq)
        self._inequality = sp.csr_matrix(
            (np.zeros(len(places)), col[places], np.concatenate([[0], np.cumsum(counts)])),
            shape=(tr.ng - self.n_eq, tr.nz),
        )
        self._inequality_places = places
        # The equality rows' nonzeros and their flat places in a dense (n_eq, nz) buffer.
        self._equality_places = np.flatnonzero(row < self.n_eq)
        self._equality_flat = row[self._equality_places] * tr.nz + col[self._equality_places]
        self._jac_eq = np.zeros((self.n_eq, tr.nz))
        self._jac_rows, self._jac_cols = row, col  # of every nonzero
        # Its transpose on the same arrays (built once: building it takes ten times its product).
        self.inequality_transposed = self._inequality.T
        if not np.shares_memory(self.inequality_transposed.data, self._inequality.data):
            raise RuntimeError("the transposed inequality rows do not share their values")

    def evaluate(self, z, par, lam):
        """Objective, gradient, constraints, the Jacobian's equality rows (dense; the
        inequality rows: `inequality_jacobian`), and the Lagrangian Hessian (a
        `_SectionHessian`, holding this evaluation's blocks)."""
        f, grad, g = self._first_order(z, par)
        self._hessian.update(self._hessians(self._hessian.point_values(z), par, lam)[0])
        # jac and the Hessian are overwritten by the next evaluation (the SQP uses them once)
        return f, grad, g, self._equality_jacobian(), self._hessian

    @property
    def hessian(self) -> _SectionHessian:
        """The last evaluation's Lagrangian Hessian (`evaluate`)."""
        return self._hessian

    def first_order(self, z, par):
        """Objective, gradient and constraints at z (copies), with the Jacobian's nonzeros
        (`jacobian_nonzeros`), but neither the Hessian nor the Jacobian's matrices: the
        last evaluation's factors, Hessian and inequality rows are left as they were."""
        return self._first_order(z, par)

    def _first_order(self, z, par):
        f, grad, g, _ = self._step(z, par)
        return float(f[0, 0]), grad.ravel().copy(), g.ravel().copy()

    def jacobian_nonzeros(self) -> np.ndarray:
        """The last evaluation's Jacobian nonzeros (CCS order; a buffer)."""
        return self._step.nonzeros(3)

    def transposed_product(self, nonzeros: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """J' lam for the Jacobian of these nonzeros."""
        weights = nonzeros * lam.take(self._jac_rows)
        return np.bincount(self._jac_cols, weights=weights, minlength=self.nz)

    def _equality_jacobian(self) -> np.ndarray:
        """The last evaluation's Jacobian rows of the equalities, dense (a buffer)."""
        nonzeros = self.jacobian_nonzeros()
        self._jac_eq.ravel()[self._equality_flat] = nonzeros.take(self._equality_places)
        return self._jac_eq

    def inequality_jacobian(self) -> sp.csr_matrix:
        """The last evaluation's Jacobian rows of the inequalities as a sparse matrix, for
        its products with the null-space basis (7 % of the AVP Jacobian's entries are
        nonzero): of those rows alone and by rows, half the time of the whole Jacobian's
        product by columns on racing. `inequality_transposed` holds its transpose."""
        self._inequality.data[:] = self.jacobian_nonzeros().take(self._inequality_places)
        return self._inequality

    def objective(self, z, par) -> tuple[float, np.ndarray]:
        """Objective and constraints at z."""
        f, g = self._objective(z, par)
        return float(f[0, 0]), g.ravel().copy()

    def projection(self, z, par, lbg: np.ndarray) -> np.ndarray | None:
        """The shortest move of z (scaled units) onto the equalities as linearized at z,
        J' (J J')^-1 (lbg - g) over `movable`; None when J J' is singular."""
        _, _, g, _ = self._step(z, par)
        a = self._equality_jacobian()[:, self.movable]
        # J J' by a product (78 us on racing, syrk's wrapper 110) and its transpose handed
        # over, the same matrix in LAPACK's column order (no copy)
        chol, info = _POTRF((a @ a.T).T, lower=1, overwrite_a=1)
        if info:
            return None
        y, info = _POTRS(chol, lbg[: self.n_eq] - g.ravel()[: self.n_eq], lower=1)
        out = np.zeros(self.nz)
        out[self.movable] = a.T @ y
        return out if info == 0 and np.all(np.isfinite(out)) else None

    def correction(self, lbg: np.ndarray, g: np.ndarray) -> np.ndarray:
        """The move of the dependent coefficients that makes the equalities, as linearized
        at the last factored Jacobian (`elimination`), hold where they are g."""
        out = np.zeros(self.nz)
        out[self.dependent] = self.elimination.solve(lbg[: self.n_eq] - g[: self.n_eq])
        return out


class _SectionHessian:
    """The Lagrangian Hessian as one dense block per section, assembled from the points'
    Hessians (see `NlpFunctions`): products with it, and the dense matrix for checks."""

    def __init__(self, tr: Transcription):
        points = tr.points
        self.nz, nv, ns, m1 = tr.nz, tr.nv, tr.ns, tr.m1
        # Block i's entry (v, c), (w, d) is sum over its points of basis_c basis_d H[v, w]
        # scale_v scale_w: one product of a constant (sections * m1^2, points) matrix with
        # the points' scaled Hessians (points, nv^2).
        spread = np.zeros((ns, m1, m1, len(points)))
        for k, p in enumerate(points):
            spread[p.section, :, :, k] = np.outer(p.basis, p.basis)
        self._spread = spread.reshape(ns * m1 * m1, len(points))
        self._scale2 = np.outer(tr.scale, tr.scale).ravel()
        self.blocks_index = tr.section_blocks()  # z indices of block i, in (v, c) order
        self.blocks = np.zeros((ns, nv * m1, nv * m1))
        self._nv, self._ns, self._m1, self._np = nv, ns, m1, len(points)
        # y_v at point k is scale_v times the basis row dotted with v's m1 coefficients on
        # the point's section: their places and weights, gathered (a dense matrix of the
        # points' rows, 2 % nonzero, was 400 kB on racing).
        self._places = np.zeros((len(points), nv, m1), int)
        self._weights = np.zeros((len(points), nv, m1))
        for k, p in enumerate(points):
            for v in range(nv):
                first = (v * ns + p.section) * m1
                self._places[k, v] = np.arange(first, first + m1)
                self._weights[k, v] = tr.scale[v] * p.basis

    def point_values(self, z: np.ndarray) -> np.ndarray:
        """Y, the variables' unscaled values at every point (nv x points)."""
        return (z.take(self._places) * self._weights).sum(axis=2).T

    def update(self, point_hessians: np.ndarray) -> None:
        """Assemble the blocks from the points' Hessians (nv x nv * points)."""
        nv, ns, m1 = self._nv, self._ns, self._m1
        h = point_hessians.reshape(nv, self._np, nv).transpose(1, 0, 2).reshape(self._np, -1)
        out = self._spread @ (h * self._scale2)  # (ns * m1 * m1, nv * nv)
        self.blocks[:] = (
            out.reshape(ns, m1, m1, nv, nv).transpose(0, 3, 1, 4, 2).reshape(self.blocks.shape)
        )

    def __matmul__(self, other: np.ndarray) -> np.ndarray:
        """H @ other, other a vector or a matrix of nz rows."""
        out = np.zeros(other.shape)
        for index, block in zip(self.blocks_index, self.blocks, strict=True):
            out[index] = block @ other[index]
        return out

    def dense(self) -> np.ndarray:
        """The whole nz x nz matrix."""
        out = np.zeros((self.nz, self.nz))
        for index, block in zip(self.blocks_index, self.blocks, strict=True):
            out[np.ix_(index, index)] = block
        return out

    def finite(self) -> bool:
        return bool(np.isfinite(self.blocks).all())


class Elimination:
    """Solves with the equality Jacobian's dependent block D (rows: initial state,
    continuity, collocation; columns: the dependent coefficients), section by section.

    A section's collocation rows hold only its own coefficients, and continuity ties it
    to the section before, so D is block lower triangular by section: a block's rows are
    those whose latest dependent coefficient lies on its section. Factoring the blocks
    (about 40 x 40 each) costs a tenth of one LU of D (124 x 124 on the AVP problem).
    One block of all rows when the pattern does not split so (then it is one dense LU).
    """

    def __init__(self, pattern: np.ndarray, dependent: np.ndarray, section: np.ndarray):
        d = pattern[:, dependent]
        col_section = section[dependent]
        row_section = np.array([col_section[r].max() if r.any() else -1 for r in d])
        self.blocks = []  # (rows, columns) in D, section by section
        for i in np.unique(col_section):
            rows, cols = np.flatnonzero(row_section == i), np.flatnonzero(col_section == i)
            if len(rows) != len(cols):
                self.blocks = [(np.arange(len(d)), np.arange(len(d)))]
                break
            self.blocks.append((rows, cols))
        # Flat places in the equality Jacobian (rows x all coefficients) of every block and
        # of its coupling to the blocks before: gathered by one take each.
        nz, done = pattern.shape[1], np.zeros(0, int)
        self._places = []
        for rows, cols in self.blocks:
            block = (rows[:, None] * nz + dependent[cols][None, :]).ravel()
            coupling = (rows[:, None] * nz + dependent[done][None, :]).ravel()
            self._places.append((block, (len(rows), len(cols)), coupling, done))
            done = np.concatenate([done, cols])
        self._getrf, self._getrs = sla.get_lapack_funcs(("getrf", "getrs"), (d.astype(float),))

    def factor(self, jac_eq: np.ndarray) -> bool:
        """Factor D of this Jacobian's equality rows; False when a block is singular."""
        flat = jac_eq.ravel()
        self._factors, self._couplings = [], []
        for block, shape, coupling, done in self._places:
            lu, piv, info = self._getrf(flat.take(block).reshape(shape), overwrite_a=True)
            pivots = np.abs(lu.diagonal())
            if info != 0 or not pivots.min() >= 1e-12:  # also false for nan
                return False
            self._factors.append((lu, piv))
            self._couplings.append((flat.take(coupling).reshape(shape[0], len(done)), done))
        return True

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """X with D X = rhs (rows of D by rows of rhs), forward block by block."""
        out = np.empty(rhs.shape)
        for (rows, cols), (lu, piv), (coupling, done) in zip(
            self.blocks, self._factors, self._couplings, strict=True
        ):
            b = rhs[rows] - coupling @ out[done] if len(done) else rhs[rows]
            out[cols] = self._getrs(lu, piv, b)[0]
        return out

    def solve_transposed(self, rhs: np.ndarray) -> np.ndarray:
        """y with D' y = rhs (rhs by the columns of D), backward block by block."""
        out = np.empty(len(rhs))
        b = np.array(rhs, dtype=float)
        for (rows, cols), (lu, piv), (coupling, done) in reversed(
            list(zip(self.blocks, self._factors, self._couplings, strict=True))
        ):
            out[rows] = self._getrs(lu, piv, b[cols], trans=1)[0]
            if len(done):
                b[done] -= coupling.T @ out[rows]
        return out


class DenseCall:
    """A CasADi Function called through its buffer: numpy in, dense numpy out.

    Converting a DM output to numpy costs more than evaluating it (3 ms for the
    165 x 165 racing Hessian); the buffer writes the nonzeros into numpy memory.
    """

    def __init__(self, function: ca.Function, nonzeros: tuple[int, ...] = ()):
        """nonzeros: outputs returned as their nonzeros (CCS order) instead of dense:
        for a large sparse one whose dense matrix the caller does not need."""
        self._function = function
        self._buffer, self._trigger = function.buffer()
        self._names = function.name_in()
        self._inputs = [np.zeros(function.nnz_in(i)) for i in range(function.n_in())]
        self._outputs = [np.zeros(function.nnz_out(i)) for i in range(function.n_out())]
        for i, a in enumerate(self._inputs):
            if function.sparsity_in(i).nnz() != function.sparsity_in(i).numel():
                raise ValueError(f"{function.name()}: input {i} must be dense")
            self._buffer.set_arg(i, memoryview(a))
        self._places = []
        for i, a in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(a))
            sp = function.sparsity_out(i)
            colind, row = sp.get_ccs()
            cols = np.repeat(np.arange(sp.size2()), np.diff(colind))
            self._places.append((sp.shape, np.asarray(row, dtype=int) * sp.size2() + cols))
        self._dense = [np.zeros(shape) for shape, _ in self._places]  # reused by every call
        self._scatter = [i not in nonzeros for i in range(len(self._outputs))]
        for i in nonzeros:
            self._dense[i] = self._outputs[i]

    def nonzeros(self, i: int) -> np.ndarray:
        """Output i's nonzeros of the last call (its buffer, column-major)."""
        return self._outputs[i]

    def stats(self) -> dict:
        """The function's statistics of the last call (for a solver: its outcome)."""
        return self._buffer.stats()

    def named(self, **inputs) -> list[np.ndarray]:
        """Call by input name; inputs left out are zero."""
        unknown = set(inputs) - set(self._names)
        if unknown:
            raise ValueError(f"unknown inputs {sorted(unknown)}; the function has {self._names}")
        pairs = zip(self._names, self._inputs, strict=True)
        return self(*(inputs.get(k, np.zeros(a.size)) for k, a in pairs))

    def __call__(self, *args) -> list[np.ndarray]:
        """The outputs as dense arrays, written in place: valid until the next call."""
        for a, value in zip(self._inputs, args, strict=True):
            a[:] = np.asarray(value, dtype=float).ravel(order="F")  # CasADi is column-major
        self._trigger()
        for a, dense, (_, place), scatter in zip(
            self._outputs, self._dense, self._places, self._scatter, strict=True
        ):
            if scatter:
                dense.ravel()[place] = a  # the structural zeros stay zero
        return self._dense


@dataclass(frozen=True)
class QpResult:
    """Solution of a reduced QP: step y, inequality multipliers, outcome, iterations."""

    y: np.ndarray
    lam: np.ndarray
    ok: bool
    infeasible: bool
    iterations: int


@dataclass
class OsqpQp:
    """OSQP (ADMM) on the dense reduced QP. eps_abs, eps_rel: OSQP's tolerances."""

    eps_abs: float = 1e-6
    eps_rel: float = 1e-6
    max_iter: int = 10_000
    polishing: bool = False  # OSQP prints a line whenever polishing finds no active set
    name: str = "osqp"

    def reset(self) -> None:
        """Forget the solver's state, so that a new run does not depend on the last."""
        self._solver = None

    def prepare(self, n: int, m: int) -> None:
        self._triu = np.triu_indices(n)
        order = np.lexsort((self._triu[0], self._triu[1]))  # CSC order: by column, then row
        self._p_index = (self._triu[0][order], self._triu[1][order])
        self._solver = None

    def solve(self, h, g, a, lo, hi, lam0) -> QpResult:
        px = h[self._p_index]
        ax = a.ravel(order="F")
        if self._solver is None:
            n = h.shape[0]
            p = sp.csc_matrix((px, (self._p_index[0], self._p_index[1])), shape=(n, n))
            amat = sp.csc_matrix(np.ones_like(a))
            amat.data = ax
            self._solver = osqp.OSQP()
            self._solver.setup(
                p, g, amat, lo, hi, verbose=False, eps_abs=self.eps_abs, eps_rel=self.eps_rel,
                max_iter=self.max_iter, polishing=self.polishing, warm_starting=True,
            )  # fmt: skip
        else:
            self._solver.update(q=g, l=lo, u=hi, Px=px, Ax=ax)
        self._solver.warm_start(x=np.zeros(len(g)), y=lam0)
        res = self._solver.solve(raise_error=False)
        st = osqp.SolverStatus
        status = res.info.status_val
        ok = status in (st.OSQP_SOLVED, st.OSQP_SOLVED_INACCURATE)
        infeasible = status in (st.OSQP_PRIMAL_INFEASIBLE, st.OSQP_PRIMAL_INFEASIBLE_INACCURATE)
        return QpResult(res.x, res.y, ok, infeasible, int(res.info.iter))


@dataclass
class DaqpQp:
    """DAQP (a dual active-set QP) on the dense reduced QP, through its own Python package:
    half the time of the same solver behind CasADi's conic interface (0.28 against 0.57 ms
    on the AVP problem, the same solutions), most of it DAQP's own setup (the Cholesky
    factor of h and the constraints in its terms).

    hot_start: start from the active set of the multipliers handed in (the SQP's last
    iterate's): on the AVP replay of `bench_nmpc_avp.py` 2.7 instead of 38 active-set
    changes per solve. iter_limit: a QP that takes more changes is a failed one (at
    DAQP's own limit, 10 000, a QP of the racing problem broken by huge multipliers took
    100-250 ms).
    A QP of the same h and a (the same arrays) as the last one solved keeps DAQP's setup
    and changes only the gradient and the bounds, hot-started as above
    (a frozen SQP iteration's, a second-order correction's): 63 against 202 us on the
    AVP problem's recorded QPs, 77 against 283 on racing's, the same solutions to the bit
    and the same active-set changes. The SQP never changes an array it handed in.
    """

    hot_start: bool = True
    iter_limit: int = 1000
    name: str = "daqp"
    any_rows: ClassVar[bool] = True  # each QP may have a count of rows of its own

    def prepare(self, n: int, m: int) -> None:
        import daqp

        self._daqp = daqp
        self._model = daqp.Model()
        self.reset()

    def reset(self) -> None:
        """Forget the last QP's setup."""
        self._set_up = None  # (h, a) of the model's setup, after a successful solve

    def solve(self, h, g, a, lo, hi, lam0) -> QpResult:
        model = self._model
        # DAQP copies what it is handed (its workspace holds no reference to these).
        g, lo, hi = (np.ascontiguousarray(v, dtype=float) for v in (g, lo, hi))
        sense = np.zeros(len(lo), dtype=np.int32)  # every row an inequality, none active
        if self._set_up is not None and self._set_up[0] is h and self._set_up[1] is a:
            # The start's active set given as the multipliers' signs (upper 1, lower 1 | 2),
            # as dual_start gives it: left to the last solve's state, DAQP called a QP
            # optimal whose solution broke its constraints by 2.2 (one DAQP found
            # infeasible from a new setup).
            if self.hot_start:
                lam0 = np.asarray(lam0)
                sense[lam0 > 0.0], sense[lam0 < 0.0] = 1, 3
            model.update(f=g, bupper=hi, blower=lo, sense=sense)
        else:
            start = {"dual_start": np.asarray(lam0, dtype=float)} if self.hot_start else {}
            dense = np.ascontiguousarray(a)
            # A new workspace: one set up again keeps state of its last solve, so a QP's
            # outcome would depend on the QPs before it (a resumed run then differs).
            self._model = model = self._daqp.Model()
            model.settings = {"iter_limit": self.iter_limit}
            flag, _ = model.setup(h, g, dense, hi, lo, sense, **start)
            if flag < 0:  # found infeasible (-1) or broken in the setup: nothing to solve
                self._set_up = None
                return QpResult(np.zeros(len(g)), np.zeros(len(lo)), False, flag == -1, 0)
        x, _, flag, info = model.solve()
        # exit flags: 1 optimal, 2 optimal with soft constraints, -1 primal infeasible
        ok = flag in (1, 2)
        self._set_up = (h, a) if ok else None
        return QpResult(
            np.asarray(x, dtype=float), np.asarray(info["lam"], dtype=float), ok, flag == -1,
            int(info["iterations"]),
        )  # fmt: skip


@dataclass
class ConicQp:
    """An active-set QP from CasADi's wheel on the dense reduced QP: 'qpoases' or 'daqp'."""

    plugin: str = "qpoases"

    @property
    def name(self) -> str:
        return self.plugin

    def prepare(self, n: int, m: int) -> None:
        self._shape = (n, m)
        self._x0 = np.zeros(n)
        self.reset()

    def reset(self) -> None:
        """A fresh QP instance: hot starts then never carry over from another run."""
        n, m = self._shape
        opts = {"error_on_fail": False}
        if self.plugin == "qpoases":
            opts |= {"printLevel": "none"}
        shape = {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(m, n)}
        self._solver = DenseCall(ca.conic("qp", self.plugin, shape, opts))

    def solve(self, h, g, a, lo, hi, lam0) -> QpResult:
        free = np.full(len(g), np.inf)
        x, _, lam_a, _ = self._solver.named(
            h=h, g=g, a=a, lba=lo, uba=hi, lbx=-free, ubx=free, x0=self._x0, lam_a0=lam0
        )
        stats = self._solver.stats()
        unified = str(stats.get("unified_return_status", ""))
        infeasible = "INFEASIBLE" in unified or "infeasib" in str(stats.get("return_status"))
        return QpResult(
            x.ravel().copy(),
            lam_a.ravel().copy(),
            bool(stats["success"]),
            infeasible,
            max(int(stats.get("iter_count", 0)), 0),  # DAQP does not count (-1)
        )


class _Linearization(NamedTuple):
    """An SQP iteration's QP at its point: the cost, its gradient (corrected when frozen,
    see `Sqp.frozen`), the constraints, the Lagrangian Hessian, the step's particular part,
    the null-space basis, the reduced Hessian made positive, the Hessian's product with
    the basis (transposed), the inequality Jacobian and the product with the basis of the
    rows the QP is given, the QP's gradient, the gradient's correction (None when fresh),
    the inequalities at the particular part, every row's product with the basis, the rows
    the QP is given, and once the QP is solved its multipliers (every row's; for the step's
    second-order correction, `Sqp._corrected`)."""

    f: float
    grad: np.ndarray
    g: np.ndarray
    hess: _SectionHessian
    dz_p: np.ndarray
    null: np.ndarray
    h: np.ndarray
    hess_null: np.ndarray
    a_in: sp.csr_matrix
    a_null: np.ndarray
    qp_grad: np.ndarray
    correction: np.ndarray | None
    shift: np.ndarray  # the inequalities at dz_p, linearized
    a_full: np.ndarray  # every inequality row's product with the basis
    rows: np.ndarray | None  # the rows of a_full in a_null, the QP's (`Sqp.screen`); None: all
    lam: np.ndarray | None = None


@dataclass
class Sqp:
    """Reduced-space SQP with full steps (see the module docstring).

    Converged when the step's largest entry is under tol_step (scaled units)
    and the constraints then hold to tol_feas, or (with tol_cost) when the QP's step
    would gain less than tol_cost of the cost from a point that holds them;
    max_iter caps the iterations.
    A step that raises the l1 merit function is halved up to `backtracks` times.
    """

    qp: OsqpQp | ConicQp | DaqpQp
    max_iter: int = 15
    tol_step: float = 1e-3
    tol_feas: float = 1e-3
    hessian_floor: float = 1e-4
    backtracks: int = 5
    trusted_step: float = 0.1
    budget: float | None = None
    clock: str = "wall"  # of the budget: a key of CLOCKS
    codegen: bool = False  # evaluate the NLP functions as compiled C (`exampc.nmpc.codegen`)
    # Convexify the reduced Hessian along the active constraints (see `_positive`), where
    # the negative curvature is the active constraints' (AVP's barriers); off, it is only
    # mirrored, as on racing's converged solves, whose negative curvature is not along its
    # active rows (see `exampc.scenarios.racing.racing_nmpc`). A stopped solve must end
    # near its constraints, and the rho A'A keeps the steps near the active ones:
    # `real_time` and `within` turn it on (budgeted laps of circuits 0-7 mirrored only,
    # alone and interleaved with it: 352 fallbacks against 146).
    convexify: bool = True
    # Converged also when, from a point within tol_feas of the constraints, the QP's step
    # would gain less than tol_cost times max(1, |cost|) (None: by the step's size only):
    # for a cost normalized to about 1 that is flat in some directions (racing's).
    tol_cost: float | None = None
    # Multipliers past this (scaled units) are reset to zero before the Hessian is built.
    # Far from a solution they feed back through the Lagrangian Hessian (a Hessian grown by
    # large multipliers gives QP multipliers larger still): on racing steps they reached
    # 1e10 within 10 iterations, the reduced Hessian's eigenvalues 1e12-1e15, and DAQP
    # called the QP infeasible where it is not; a huge Hessian also makes the steps so
    # short that the step test calls any point converged. Converged racing plans have
    # multipliers up to 1e5-1e6: reset at 1e5, a converged lap of circuit 0 stopped after
    # 9 s of failed solves. None: never reset.
    max_multiplier: float | None = 1e7
    # After a full step the damping (see DAMPING) shrinks by damping_decay, and drops to
    # zero under damping_off. Reset to zero after one full step, the damping let the QP's
    # long steps back at once: on racing, where the cost is flat in directions that the
    # dynamics bend, full steps then alternated with steps cut to 1/8-1/32 (a cycle per
    # 2-4 iterations); halved instead (`racing.SQP_OPTIONS`), 4.3 % of the recorded
    # converged solves of circuit 8 stop at the iteration limit instead of 6.7 %.
    damping_decay: float = 0.1
    damping_off: float = DAMPING
    # A solve stopped (iteration limit or budget) off its constraints: its last iterate is
    # moved onto the equalities up to this many times (`_restored`, 40-50 us each on
    # racing) before it is judged. Where the SQP stops short, the iterate is mostly off
    # the dynamics alone: on 949 recorded racing steps of circuit 8 stopped at 5
    # iterations, 3.2 % instead of 6.7 % were left off the 0.05 of a budgeted solve.
    restore: int = 3
    # A step the merit rejects is still taken when it lowers the cost and its largest
    # violation (scaled) stays under a funnel of this width, which narrows halfway to each
    # new iterate's violation, no lower than tol_feas (the next step's Newton part on the
    # equalities pulls the iterate back in); None: the merit test alone. With a penalty mu
    # grown on one iteration's spurious multipliers (1e7-1e10 on racing), the merit took
    # no step that raised the violation, so steps along the curved dynamics (the tyres'
    # rows) were cut for 20-30 iterations: on 4626 recorded converged steps of circuit 8,
    # 104 stopped at the iteration limit, 19 with the funnel (the typical solve pays a
    # little: interleaved on 2000 of them, a median of 9.2 against 8.7 ms, at the same
    # median iterations). A stopped solve must end near its constraints, so `real_time`
    # and `within` turn it off (capped at 4 iterations, the same replay left 7.2 % instead
    # of 5.3 % of the steps off RTI_TOL_FEAS with it).
    funnel: float | None = 1e-2
    # The second-order correction of a rejected full step re-solves the step's QP
    # (`_corrected`); off, it moves the dependent coefficients onto the equalities alone,
    # without a QP. Per iteration the QP's is better (recorded racing steps of circuit 8
    # capped at 4 / 6 iterations: 5.3 / 3.1 % left off RTI_TOL_FEAS against 5.8 / 3.4 %),
    # but it costs a QP: within a 15 ms budget it left 2.5 % off against 2.1 % (circuit 3:
    # 1.5 against 0.9 %), so `within` turns it off.
    qp_correction: bool = True
    # The merit's penalty by constraint row, each at least 1.1 times that row's largest
    # multiplier so far in the solve (Powell's weights), instead of one penalty for every
    # row at 1.1 times the largest multiplier of any. Exact either way; with one penalty a
    # row of small multiplier costs as much as the row of the largest: on racing, with
    # multipliers of ~400 on some rows, steps whose second-order correction left the others
    # 1e-3-3e-3 off for a cost gain of 5e-3 were cut to 1/8, every fourth iteration of a
    # walk along a curved valley. On 1249 recorded converged steps of circuit 8, solves of
    # >= 15 iterations 19 -> 9, p99 22.9 -> 15.8 ms; on 1499 of circuits 0 and 3, 33 -> 27
    # and 31 -> 26. A stopped solve must end near its constraints, and steps that the
    # weights let leave the rows of small multipliers do not: `real_time` and `within` turn
    # it off (budgeted laps of circuits 0-2, alone: 18 / 22 / 12 fallbacks with it, 11 / 7 /
    # 5 without).
    row_penalties: bool = False
    # Move the start onto the equalities (`NlpFunctions.projection`) before the first
    # iteration, when it is off the constraints by more than this (scaled); None: never.
    # One Jacobian and a Cholesky of J J' (0.25 ms on racing). Racing's shifted plans
    # start off their dynamics (the rates' top coefficients are unseen at the collocation
    # points, and the next plan's points lie between them); moving the states alone onto
    # them was worse than nothing (see README "Racing"). The shortest move, controls
    # included: on 999 recorded converged steps of circuit 8,
    # 4.81 -> 3.58 iterations on average, 50 -> 21 solves of 15 or more; budgeted
    # (15 ms) on 1499 of circuit 0, 76 -> 10 left off RTI_TOL_FEAS. Not on AVP: a
    # 10-scenario campaign's warm median went from 3.4 to 4.8 ms with it. No move longer
    # than PROJECTION_REACH is taken, and a solve without a budget that fails from the
    # moved start is solved again from the start as it was.
    project_start: float | None = None
    # With tol_cost: where the QP's step would gain under tol_cost but the point is off its
    # constraints by more than tol_feas (and less than RTI_TOL_FEAS), move it onto the
    # equalities (`_restored`, up to `restore` times) and stop there if that brings it
    # within tol_feas. Else the steps left wander along the directions the cost is flat
    # in, each breaking the constraints by its own second-order error: recorded racing
    # solves walked 10-20 full steps of 0.05-0.13 (scaled) so, each gaining 1e-6 of a cost
    # of 0.8, 1e-3-2e-2 off. On recorded converged steps of circuits 0, 3, 5, 8 and 17,
    # 12-16 % fewer iterations.
    settle: bool = True
    # With tol_cost: a full step from a point where the QP's step changes the cost by
    # under tol_cost either way (a step onto the constraints along directions the cost is
    # flat in) ends the solve where it lands when that holds the constraints to tol_feas,
    # without the QP of the new point, which would find it stationary too: on 1500
    # recorded converged steps of circuit 8, the same plans to the bit, 2.38 instead of
    # 2.75 QPs a solve, the median 15 % shorter. (Settling such a point onto the
    # constraints as well saved 0.1 QP a solve more but stopped some solves that the
    # QP would have gone on with, 9e-4 dearer.) Off: every point's own QP judges it.
    flat_step: bool = True
    # After a trusted full step (at most trusted_step, contracting) that moved the
    # multipliers by at most FROZEN_MULTIPLIERS, the next iteration reuses that one's
    # Jacobian factors, null space, Hessian and reduced Hessian, and evaluates the cost's
    # gradient and the constraints alone, the gradient corrected by (J - J_frozen)' lam:
    # an SQP with an inexact Jacobian and the Lagrangian's exact gradient (adjoint-based),
    # whose fixed points are the NLP's own KKT points. Never two in a row. On the AVP
    # replay of `bench_nmpc_avp.py` (3 runs of 20 s), 37 % of the iterations; the median
    # step 1.27-1.33x faster than with fresh iterations only (seeds 0 and 13, with
    # `DaqpQp` keeping its setup), the plans 6e-6 (median, scaled) from theirs.
    # Its QP failing, the iteration is done again fresh. Racing keeps it off (see
    # `exampc.scenarios.racing.racing_nmpc`).
    frozen: bool = True
    # The QP is given only the inequality rows within this much (scaled units) of their
    # bounds at the step's particular part and those active in the start. Every other row
    # is checked at the QP's solution, and those it breaks by more than SCREEN_TOL join and
    # the QP is solved again from the solution's active set. The QP being convex, a
    # solution of its rows that holds the others is the whole QP's (their multipliers 0):
    # the same steps to round-off. DAQP's setup costs about 1 us a row: on recorded racing
    # QPs of circuit 8, 85 of 368 rows (median), a setup and solve of 124 against 410 us,
    # 2.7 % of them solved again. (Distances scaled by the rows' norms kept 61 rows for 4 %
    # solved again, but the norms cost what the rows saved.) None, or a QP that takes only
    # one count of rows (`any_rows` false): every row.
    screen: float | None = 0.5

    @property
    def name(self) -> str:
        return f"sqp-{self.qp.name}"

    def prepare(self, tr: Transcription) -> None:
        self._fun = NlpFunctions(tr, self.codegen)
        self.qp.prepare(tr.nz - self._fun.n_eq, tr.ng - self._fun.n_eq)

    def lagrangian(self, z, par, lam) -> tuple[float, np.ndarray, np.ndarray]:
        """Objective, constraints and the Lagrangian's gradient grad f + J' lam at z, by
        the prepared functions (`Transcription.lagrangian_function`'s outputs). For use
        between solves: it overwrites the Jacobian's buffer, a solve's last evaluation."""
        f, grad, g = self._fun.first_order(z, par)
        return f, g, grad + self._fun.transposed_product(self._fun.jacobian_nonzeros(), lam)

    def real_time(self, iterations: int = 1) -> Sqp:
        """This prepared SQP at `iterations` per solve (real-time iteration, RTI).

        Shares the NLP functions and the QP (with its hot start). The last
        iterate is used as it is: only a breakdown or an iterate off the
        constraints by more than RTI_TOL_FEAS fails.
        """
        rti = replace(self, max_iter=iterations, **STOPPED)
        rti._fun = self._fun
        return rti

    def within(self, budget: float, clock: str = "wall") -> Sqp:
        """This prepared SQP with a time budget (s) per solve, as a real-time controller runs it.

        No iteration starts that would end past the budget if it took as long as
        the slowest of the solve so far; the last iterate is then used as it is, failing
        only when it is off the constraints by more than RTI_TOL_FEAS (as a
        real-time iteration). Shares the NLP functions and the QP. clock: what the
        budget counts, a key of CLOCKS.
        """
        _check_budget(budget, clock)
        timed = replace(self, budget=float(budget), clock=clock, qp_correction=False, **STOPPED)
        timed._fun = self._fun
        return timed

    def reset(self) -> None:
        self.qp.reset()

    def solve(self, z, lam, par, lbg, ubg) -> SolverResult:
        if self.project_start is None:
            return self._iterate(z, lam, par, lbg, ubg)
        moved = _projected(self._fun, z, par, lbg, ubg, self.project_start)
        result = self._iterate(moved, lam, par, lbg, ubg)
        if moved is z or self.budget is not None or result.status in ACCEPTED:
            return result
        # A move that halves the violation can still lead the SQP away where the start as it
        # was converges (recorded laps of circuits 8 and 3, one step of 2000 each: INFEASIBLE
        # after 28 iterations, against SOLVED in 12 and ITERATION_LIMIT): solved again.
        again = self._iterate(z, lam, par, lbg, ubg)
        return replace(
            again, sqp_iter=result.sqp_iter + again.sqp_iter, qp_iter=result.qp_iter + again.qp_iter
        )

    def _iterate(self, z, lam, par, lbg, ubg) -> SolverResult:
        fun = self._fun
        qp_iter, it, last = 0, 0, None
        status = SolveStatus.ITERATION_LIMIT
        clock = CLOCKS[self.clock]
        start = last_start = clock()
        slowest = 0.0  # s, the longest iteration of this solve so far
        previous = np.inf  # the last step's largest entry
        previous_full = np.inf  # the same, when that step was a full one
        # The merit function's penalty, which only grows within a solve: with each
        # iteration's own multipliers, two points can each have the lower merit (a 2-cycle
        # of full steps was seen).
        mu = np.zeros(len(lbg)) if self.row_penalties else 0.0
        damping = 0.0  # added to the reduced Hessian's eigenvalues after short steps
        width = self.funnel
        frozen = model = None  # the Jacobian nonzeros of the model the next iteration reuses
        for it in range(1, self.max_iter + 1):
            if self.budget is not None and it > 1:
                now = clock()
                slowest, last_start = max(slowest, now - last_start), now
                if now - start + slowest > self.budget:  # one more might end past the budget
                    it -= 1
                    break
            if self.max_multiplier is not None and np.abs(lam).max() > self.max_multiplier:
                lam = np.zeros_like(lam)  # this Hessian is the cost's alone
            lin = self._linearized(z, par, lam, lbg, ubg, damping, frozen, model)
            res, lin = self._qp(lin, lam, lbg, ubg)
            if frozen is not None and not (res is not None and res.ok):
                # The frozen linearization's QP failed: a fresh one's may not.
                qp_iter += 0 if res is None else res.iterations
                lin = self._linearized(z, par, lam, lbg, ubg, damping, None, None)
                res, lin = self._qp(lin, lam, lbg, ubg)
            if res is None:
                status = SolveStatus.FAILED
                break
            qp_iter += res.iterations
            if not res.ok:
                status = SolveStatus.INFEASIBLE if res.infeasible else SolveStatus.FAILED
                break
            f, grad, g, hess, dz_p, null = lin.f, lin.grad, lin.g, lin.hess, lin.dz_p, lin.null
            dz = dz_p + null @ res.y
            flat = False  # this step is one from a point stationary in its cost
            if self.tol_cost is not None:
                # The cost the step would gain on the QP's model: under tol_cost (relative,
                # from a point that holds the constraints), z is stationary to it, and
                # what steps are left wander along directions the cost is flat in.
                gain = -(grad @ dz_p + res.y @ (0.5 * (lin.h @ res.y) + lin.qp_grad))
                if lin.correction is not None:  # the cost's own gradient, not the corrected one
                    gain += lin.correction @ dz
                tol_gain = self.tol_cost * max(1.0, abs(f))
                if gain <= tol_gain:
                    point = self._stationary((z, f, g), par, lbg, ubg)
                    if point is not None:
                        z, last, status = point[0], point, SolveStatus.SOLVED
                        break
                flat = self.flat_step and abs(gain) <= tol_gain
            model = lin._replace(lam=res.lam)
            # Equality multipliers from stationarity on the dependent coefficients.
            residual = -(grad + hess @ dz + fun.inequality_transposed @ res.lam)
            lam_eq = fun.elimination.solve_transposed(residual[fun.dependent])
            lam_qp = np.concatenate([lam_eq, res.lam])
            size = float(np.abs(dz).max())
            trusted = size <= self.trusted_step and size <= CONTRACTION * previous
            if trusted:
                step, last = 1.0, None
            else:
                if self.row_penalties:
                    mu = np.maximum(mu, 1.1 * np.abs(lam_qp))
                else:
                    mu = max(mu, 1.1 * float(np.max(np.abs(lam_qp), initial=1.0)))
                step, dz, last = self._step_length(z, dz, f, g, mu, width, par, lbg, ubg, model)
            damping = _next_damping(damping, step, self.damping_decay, self.damping_off)
            if width is not None and last is not None:  # the funnel narrows
                width = max(self.tol_feas, 0.5 * (width + violation(last[2], lbg, ubg)))
            previous = step * size
            lam_move = step * (lam_qp - lam)
            largest = max(1.0, float(np.abs(lam).max()))
            reuse = (  # the next iteration frozen (see `frozen`)
                self.frozen and frozen is None and trusted
                and np.abs(lam_move).max() <= FROZEN_MULTIPLIERS * largest
            )  # fmt: skip
            z, lam = z + step * dz, lam + lam_move
            if not np.isfinite(z).all():
                status = SolveStatus.FAILED
                break
            if _converged(size, step, previous_full, self.tol_step):
                # Converged in z, and done when the constraints hold there (else go on).
                last = _at(z, last, fun, par)
                if violation(last[2], lbg, ubg) <= self.tol_feas:
                    status = SolveStatus.SOLVED
                    break
            if flat and step == 1.0:
                # A full step from a point stationary in its cost, where the step changes
                # it by under tol_cost: the new point's own QP would find it stationary
                # too, so it is judged by its constraints alone, without that QP.
                last = _at(z, last, fun, par)
                if violation(last[2], lbg, ubg) <= self.tol_feas:
                    status = SolveStatus.SOLVED
                    break
            previous_full = size if step == 1.0 else np.inf
            frozen = fun.jacobian_nonzeros().copy() if reuse else None  # the model's
        final, restored = _at(z, last, fun, par), False
        if status == SolveStatus.ITERATION_LIMIT and self.restore:
            final, restored = _restored(fun, final, par, lbg, ubg, self.tol_feas, self.restore)
        return _finish(final, lam, lbg, ubg, status, it, qp_iter, self.tol_feas, restored)

    def _linearized(self, z, par, lam, lbg, ubg, damping, frozen, model):
        """The QP of an iteration at z (a `_Linearization`), or None when the functions or
        the elimination break down. frozen: None, or the Jacobian nonzeros of the last
        iteration's `model` (its `_Linearization`), whose factors, null space and reduced
        Hessian are then reused with the gradient corrected by (J - J_frozen)' lam (see
        `Sqp.frozen`)."""
        fun, ne = self._fun, self._fun.n_eq
        if frozen is not None:
            f, grad, g = fun.first_order(z, par)
            if not np.isfinite(g).all():
                return None
            correction = fun.transposed_product(fun.jacobian_nonzeros() - frozen, lam)
            grad = grad + correction
            dz_p = np.zeros(fun.nz)
            dz_p[fun.dependent] = fun.elimination.solve(lbg[:ne] - g[:ne])
            null, h, hess_null = model.null, model.h, model.hess_null
            a_in, a_null, a_full, rows = model.a_in, model.a_null, model.a_full, model.rows
            hess = fun.hessian
            shift = g[ne:] + a_in @ dz_p
        else:
            f, grad, g, jac, hess = fun.evaluate(z, par, lam)
            correction = None
            if not (np.isfinite(g).all() and hess.finite()):
                return None
            basis = _null_space(fun, jac[:ne], lbg[:ne] - g[:ne])
            if basis is None:
                return None
            dz_p, null = basis
            hess_null = (hess @ null).T
            a_in = fun.inequality_jacobian()
            a_full = a_in @ null
            shift = g[ne:] + a_in @ dz_p
            rows = self._screened(shift, lam[ne:], lbg[ne:], ubg[ne:])
            a_null = a_full if rows is None else a_full.take(rows, axis=0)
            active = None
            if self.convexify:
                largest = max(1.0, float(np.max(np.abs(lam[ne:]), initial=0.0)))
                active = a_full[np.abs(lam[ne:]) > ACTIVE * largest]
            h = _positive(hess_null @ null, self.hessian_floor, damping, active)
        qp_grad = null.T @ grad + hess_null @ dz_p
        return _Linearization(
            f, grad, g, hess, dz_p, null, h, hess_null, a_in, a_null, qp_grad, correction,
            shift, a_full, rows,
        )  # fmt: skip

    def _screened(self, shift, lam_in, lo_g, hi_g) -> np.ndarray | None:
        """The inequality rows the QP is given (see `screen`): those within it of a bound
        or active in lam_in, at least the nearest; None: every row."""
        if self.screen is None or not getattr(self.qp, "any_rows", False):
            return None
        distance = np.minimum(hi_g - shift, shift - lo_g)  # (negative: broken at y = 0)
        near = (distance < self.screen) | (lam_in != 0.0)
        if near.all():
            return None
        if not near.any():
            near[distance.argmin()] = True
        return near.nonzero()[0]

    def _qp(self, lin, lam, lbg, ubg):
        """The QP of a linearization (`_linearized`) solved, and the linearization of the
        rows it was last solved on (`_rows_qp`); (None, None) without one."""
        if lin is None:
            return None, None
        ne = self._fun.n_eq
        lo, hi = lbg[ne:] - lin.shift, ubg[ne:] - lin.shift
        return self._rows_qp(lin, lin.qp_grad, lo, hi, lam[ne:])

    def _rows_qp(self, lin, qp_grad, lo, hi, lam_in):
        """The QP of the rows lin gives it (`screen`) solved; while its solution breaks a
        row left out by more than SCREEN_TOL, those rows join and it is solved again from
        the solution's active set. Returns the result, with every row's multipliers, and
        the linearization of the rows it was last solved on."""
        iterations = 0
        while True:
            rows = lin.rows
            if rows is None:
                res = self.qp.solve(lin.h, qp_grad, lin.a_null, lo, hi, lam_in)
                iterations += res.iterations
                return QpResult(res.y, res.lam, res.ok, res.infeasible, iterations), lin
            res = self.qp.solve(lin.h, qp_grad, lin.a_null, lo[rows], hi[rows], lam_in[rows])
            iterations += res.iterations
            lam = np.zeros(len(lo))
            lam[rows] = res.lam
            if not res.ok:  # (infeasible on some of the rows: on them all)
                return QpResult(res.y, lam, False, res.infeasible, iterations), lin
            value = lin.a_full @ res.y
            broken = (value < lo - SCREEN_TOL) | (value > hi + SCREEN_TOL)
            broken[rows] = False
            if not broken.any():
                return QpResult(res.y, lam, True, False, iterations), lin
            broken[rows] = True
            rows = None if broken.all() else broken.nonzero()[0]
            a_null = lin.a_full if rows is None else lin.a_full.take(rows, axis=0)
            lin, lam_in = lin._replace(a_null=a_null, rows=rows), lam

    def _stationary(self, point, par, lbg, ubg):
        """The solution at a point (z, f, g) stationary in its cost: the point when it
        holds the constraints to tol_feas, else (with `settle`, within RTI_TOL_FEAS) the
        point moved onto them by `_restored` when that brings it within tol_feas; None
        when it is neither."""
        v = violation(point[2], lbg, ubg)
        if v <= self.tol_feas:
            return point
        if self.settle and v <= RTI_TOL_FEAS:
            moved_point, moved = _restored(
                self._fun, point, par, lbg, ubg, self.tol_feas, self.restore
            )
            if moved and violation(moved_point[2], lbg, ubg) <= self.tol_feas:
                return moved_point
        return None

    def _corrected(self, model: _Linearization, dz, g_trial, lbg, ubg):
        """The step with a second-order correction, or None when its QP fails: the QP of the
        step solved again with every constraint's value at the step's end less its linear
        part (c(z + dz) - J dz in place of c(z)), so the corrected step holds the equalities
        and the inequalities, both to second order, where the step ended. Moving the
        dependent coefficients alone (the equalities' correction, `NlpFunctions.correction`)
        broke the active inequalities instead: on racing, a path row by 1e-2-0.15 on the
        steps cut for 20 iterations of a solve; with this QP (hot-started on the step's
        active set), 141 of 4626 recorded converged steps of circuit 8 stopped at the
        iteration limit instead of 104, 16 failed instead of 2."""
        m, ne = model, self._fun.n_eq
        moved = self._fun.correction(lbg, g_trial)  # of the particular part
        shift = g_trial[ne:] + m.a_in @ (m.dz_p + moved - dz)
        qp_grad = m.qp_grad + m.hess_null @ moved
        lo, hi = lbg[ne:] - shift, ubg[ne:] - shift
        res = self._rows_qp(m, qp_grad, lo, hi, m.lam)[0]
        return m.dz_p + moved + m.null @ res.y if res.ok else None

    def _step_length(self, z, dz, f0, g, mu, width, par, lbg, ubg, model):
        """1 (the full step) unless it raises the l1 merit f + mu |violation|_1; then halve.

        A safeguard, not a line search, for the steps the SQP does not trust (those over
        `trusted_step`, scaled units, or that stopped contracting); a step that lands
        feasible, or inside the funnel `width` with a lower cost, is taken as it is. A full
        step the merit rejects is tried once more with a second-order correction
        (`_corrected` on the step's QP `model`; see `qp_correction`): the constraints'
        nonlinear error makes the l1 merit reject steps that converge (the Maratos effect;
        seen on AVP as steps cut to 1/8 for 15 iterations). Returns the step length, the
        step taken and (z, f, g) at the new point when it was evaluated.
        """
        merit0 = f0 + _l1(g, lbg, ubg, mu)
        step = 1.0
        for attempt in range(self.backtracks):
            trial = z + step * dz
            f, g_new = self._fun.objective(trial, par)
            if self._accept(f, g_new, f0, merit0, mu, width, lbg, ubg):
                return step, dz, (trial, f, g_new)
            if attempt == 0:
                if self.qp_correction:
                    soc = self._corrected(model, dz, g_new, lbg, ubg)
                else:  # the dependent coefficients alone, onto the equalities
                    soc = dz + self._fun.correction(lbg, g_new)
                if soc is not None:
                    trial = z + soc
                    f, g_new = self._fun.objective(trial, par)
                    if self._accept(f, g_new, f0, merit0, mu, width, lbg, ubg):
                        return step, soc, (trial, f, g_new)
            step *= 0.5
        return step, dz, None

    def _accept(self, f, g, f0, merit0, mu, width, lbg, ubg) -> bool:
        v = violation(g, lbg, ubg)
        if v <= self.tol_feas or (width is not None and v <= width and f < f0):
            return True
        return f + _l1(g, lbg, ubg, mu) <= merit0


def _projected(fun: NlpFunctions, z, par, lbg, ubg, above: float) -> np.ndarray:
    """z moved by `NlpFunctions.projection` where it is off the constraints by more than
    `above`, the move is at most PROJECTION_REACH long and it at least halves that
    (CONTRACTION); else z. Far off, the linearization does not hold: on the first warm
    steps of a racing lap, 12 off, moves that lowered it to 8-10 only led the SQP to an
    infeasible QP, and one of 1.06 that lowered it to 4.8 to a failed solve (30 iterations,
    against 6 from the start as it was)."""
    before = violation(fun.objective(z, par)[1], lbg, ubg)  # 10 us: no Jacobian if near
    if before <= above:
        return z
    move = fun.projection(z, par, lbg)
    if move is None or not np.max(np.abs(move)) <= PROJECTION_REACH:
        return z
    trial = z + move
    return trial if violation(fun.objective(trial, par)[1], lbg, ubg) <= CONTRACTION * before else z


def _restored(fun, final, par, lbg, ubg, tol_feas, sweeps):
    """A stopped solve's iterate (z, f, g) moved onto the equalities, linearized at the last
    factored Jacobian with the free coefficients (controls, slacks) held, while that lowers
    its largest violation and it is over tol_feas, at most `sweeps` times. Returns the
    iterate and whether it moved."""
    z, f, g = final
    best, moved = violation(g, lbg, ubg), False
    for _ in range(sweeps):
        if best <= tol_feas:
            break
        trial = z + fun.correction(lbg, g)
        f_t, g_t = fun.objective(trial, par)
        v = violation(g_t, lbg, ubg)
        if not v < best:
            break
        z, f, g, best, moved = trial, f_t, g_t, v, True
    return (z, f, g), moved


def _at(z, last, fun: NlpFunctions, par):
    """(z, f, g) at z: `last` when it was evaluated there, else evaluated."""
    if last is not None and np.array_equal(last[0], z):
        return last
    return (z, *fun.objective(z, par))


def _null_space(fun: NlpFunctions, jac_eq: np.ndarray, rhs: np.ndarray):
    """dz_p and Z: J dz = rhs iff dz = dz_p + Z y (with `fun.elimination` factored).

    Eliminates the dependent coefficients (states, control offsets) against the free
    ones; None when the dependent block is singular. Free variables no equality holds
    (the slacks) are their own columns of Z.
    """
    elim = fun.elimination
    if not elim.factor(jac_eq):
        return None
    solved = elim.solve(np.column_stack([rhs, jac_eq[:, fun.coupled]]))
    dz_p = np.zeros(fun.nz)
    dz_p[fun.dependent] = solved[:, 0]
    s = solved[:, 1:]  # Z = [-S; I] on the dependent and the (coupled) free coefficients
    # An orthonormal basis keeps the reduced QP as well conditioned as the problem. Z'Z =
    # I + S'S is >= I, so its Cholesky factor L gives one as Z L^-T at half the cost of a
    # QR of Z (0.08 against 0.2 ms on the AVP problem). LAPACK is called directly: numpy's
    # and scipy's wrappers took as long as the arithmetic on matrices this small.
    # S'S by its lower triangle alone (syrk): the upper stays zero through the Cholesky
    # factor and its inverse, so L^-1 needs no masking.
    gram = _SYRK(1.0, s, trans=1, lower=1)
    gram.flat[:: len(gram) + 1] += 1.0
    chol, info = _POTRF(gram, lower=1, overwrite_a=1)
    inverse, info_inverse = _TRTRI(chol, lower=1, overwrite_c=1)
    if info or info_inverse:
        return None
    inverse_t = inverse.T  # L^-T
    null = fun.null_template.copy()  # the uncoupled columns: unit vectors
    null.put(fun.null_places[0], -(s @ inverse_t))  # flat places: faster than np.ix_
    null.put(fun.null_places[1], inverse_t)
    return dz_p, null


_POTRF, _POTRS, _TRTRI, _SYEVR, _SYEVD = sla.get_lapack_funcs(
    ("potrf", "potrs", "trtri", "syevr", "syevd"), (np.zeros((1, 1)),)
)
(_SYRK,) = sla.get_blas_funcs(("syrk",), (np.zeros((1, 1)),))


def _positive(h: np.ndarray, floor: float, damping: float, active=None) -> np.ndarray:
    """h symmetrized and made positive definite for the QP, eigenvalues >= floor + damping.

    Near a solution the eigenvalues are above the floor but for the slacks' directions,
    whose rows of h are exactly zero (w = 0, decoupled): then a Cholesky factor of the
    rest minus floor I says so, and h changes only on the diagonal, as the
    eigendecomposition would change it: 0.02 against 0.2 ms on the AVP problem's 41 x 41
    reduced Hessian.

    With negative curvature, h is first convexified along `active` (rows of the reduced
    inequality Jacobian whose constraints are active, or None): h + rho A'A with the
    rows normalized and rho ten times the most negative eigenvalue. Where the active
    constraints hold, A y is fixed, so the QP keeps its solution and the SQP its Newton
    steps: a reduced Hessian that is indefinite on the equalities' null space but
    positive on the active constraints' (AVP, at a barrier: eigenvalues -2.7 and -0.2)
    made the mirrored steps converge linearly, at a rate of 0.56, for 10-15 iterations.
    What negative curvature is left has its eigenvalues mirrored: max(|w|, floor).
    """
    h = 0.5 * (h + h.T)
    if _floor_diagonal(h, floor, damping):
        return h
    if active is not None and len(active):
        lowest = _SYEVR(h, compute_v=0, range="I", il=1, iu=1)[0][0]
        if lowest < 0.0:
            rows = active / np.maximum(np.linalg.norm(active, axis=1), 1e-12)[:, None]
            h = h + 10.0 * abs(lowest) * (rows.T @ rows)
            if _floor_diagonal(h, floor, damping):
                return h
            return _mirrored(h, floor, damping, few=True)
    return _mirrored(h, floor, damping)


def _mirrored(h: np.ndarray, floor: float, damping: float, few: bool = False) -> np.ndarray:
    """V (max(|w|, floor) + damping) V' of h = V w V'. Rows of h that are exactly zero
    (the slacks') are eigenvectors of eigenvalue 0: they get the floor on the diagonal,
    and the rest (26 of racing's 41) is decomposed alone, a quarter of the work.
    few: few eigenvalues are expected under the floor, and only their eigenpairs are
    computed (h + sum over them of (max(|w|, floor) - w) v v'); else the whole
    decomposition (divide and conquer, `syevd`: 91 against 110 us for QL's `syev` on 26 x
    26). Racing's reduced Hessian has 9-13 of those 26 under the floor (recorded steps of
    circuit 8), where the whole one is the cheaper (107 against 152 us), and every
    converged racing iteration needs it (convexifying almost never made it positive: 1 of
    1316 on those steps); convexified, 3-5 are left."""
    index = np.flatnonzero(h.any(axis=0))
    out = np.zeros_like(h)
    out.flat[:: len(out) + 1] = floor + damping  # the zero rows': max(|0|, floor)
    if len(index):
        block = h.take(index, axis=0).take(index, axis=1)
        if few:
            bound = float(np.max(np.sum(np.abs(block), axis=1))) + 1.0  # Gershgorin: below every w
            w, v, found, _, info = _SYEVR(block, compute_v=1, range="V", vl=-bound, vu=floor)
            w, v = w[:found], v[:, :found]
            block = block + (v * (np.maximum(np.abs(w), floor) - w)) @ v.T
        else:
            w, v, info = _SYEVD(block, compute_v=1)
            block = (v * np.maximum(np.abs(w), floor)) @ v.T
        if info != 0:
            raise np.linalg.LinAlgError(f"the eigenvalues of the reduced Hessian failed ({info})")
        block.flat[:: len(block) + 1] += damping
        out.put((index[:, None] * len(out) + index).ravel(), block)  # (faster than np.ix_)
    return out


def _floor_diagonal(h: np.ndarray, floor: float, damping: float) -> bool:
    """Whether h's eigenvalues are all above floor but for exactly zero rows (by Cholesky);
    if so, h gets those rows' diagonal at floor and damping on its whole diagonal."""
    curved = h.any(axis=0)
    index = np.flatnonzero(curved)
    rest = h.take(index, axis=0).take(index, axis=1)
    rest.flat[:: len(rest) + 1] -= floor
    if _POTRF(rest, lower=1, overwrite_a=1)[1] != 0:
        return False
    h.flat[:: len(h) + 1] = np.where(curved, h.diagonal(), floor) + damping
    return True


def _next_damping(damping: float, step: float, decay: float, off: float) -> float:
    """The damping after a step of length `step`: ten times more (at least DAMPING) after one
    cut below a quarter, `decay` times as much after a full one (zero under `off`)."""
    if step < 0.25:
        return max(DAMPING, 10.0 * damping)
    if step == 1.0:
        damping *= decay
        return damping if damping >= off else 0.0
    return damping


def _converged(size: float, step: float, previous: float, tol: float) -> bool:
    """Whether the iterate after a step of largest entry `size` (length `step`) is within
    tol of the solution: the step itself was under tol, or two full steps in a row contract
    at a rate q < 1/2 and the error left, at most q / (1 - q) times the last step when
    the steps go on contracting at that rate (they contract faster near a solution, where
    full steps converge quadratically), is under tol."""
    if step * size <= tol:
        return True
    if step != 1.0 or not np.isfinite(previous) or not size < CONTRACTION * previous:
        return False
    q = size / previous
    return q / (1.0 - q) * size <= tol


def _check_budget(budget: float, clock: str) -> None:
    if not budget > 0.0:
        raise ValueError(f"a time budget must be positive, got {budget} s")
    if clock not in CLOCKS:
        raise ValueError(f"a budget's clock must be one of {sorted(CLOCKS)}, got {clock!r}")


def _l1(g, lbg, ubg, weights=1.0) -> float:
    """The l1 norm of g's bound violations, each row's by its weight (a scalar or by row)."""
    return float(np.sum(weights * (np.maximum(lbg - g, 0.0) + np.maximum(g - ubg, 0.0))))


def _finish(
    final, lam, lbg, ubg, status, sqp_iter, qp_iter, tol_feas, restored=False
) -> SolverResult:
    """The final iterate (z, f, g); one that breaks the constraints is a FAILED solve."""
    z, f, g = final
    viol = violation(g, lbg, ubg)
    if status in (SolveStatus.SOLVED, SolveStatus.ITERATION_LIMIT) and viol > tol_feas:
        status = SolveStatus.FAILED
    return SolverResult(z, lam, status, sqp_iter, qp_iter, f, viol, restored)


@dataclass
class Ipopt:
    """CasADi's IPOPT, warm-started from the guess and multipliers handed in."""

    tol: float = 1e-6
    max_iter: int = 100
    tol_feas: float = 1e-3
    name: str = "ipopt"

    budget: float | None = None
    clock: str = "wall"

    def prepare(self, tr: Transcription) -> None:
        self._tr = tr
        nlp = {"x": tr.z, "p": tr.parameters, "f": tr.f, "g": tr.g}
        opts = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": self.tol,
            "ipopt.max_iter": self.max_iter,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.mu_init": 1e-3,
        }
        if self.budget is not None:
            opts[f"ipopt.max_{self.clock}_time"] = self.budget
        self._solver = ca.nlpsol("ipopt", "ipopt", nlp, opts)

    def within(self, budget: float, clock: str = "wall") -> Ipopt:
        """IPOPT stopped after budget s of wall or (process) CPU time (its interrupted
        iterate is a FAILED solve: an interior point is of no use before it converges)."""
        _check_budget(budget, clock)
        timed = replace(self, budget=float(budget), clock=clock)
        timed.prepare(self._tr)
        return timed

    def reset(self) -> None:
        """IPOPT keeps nothing between solves but what is handed in."""

    def solve(self, z, lam, par, lbg, ubg) -> SolverResult:
        res = self._solver(x0=z, lam_g0=lam, p=par, lbg=lbg, ubg=ubg)
        stats = self._solver.stats()
        status = {
            "Solve_Succeeded": SolveStatus.SOLVED,
            "Solved_To_Acceptable_Level": SolveStatus.SOLVED,
            "Maximum_Iterations_Exceeded": SolveStatus.ITERATION_LIMIT,
            "Infeasible_Problem_Detected": SolveStatus.INFEASIBLE,
        }.get(stats.get("return_status", ""), SolveStatus.FAILED)
        n_iter = int(stats.get("iter_count", 0))
        z, lam = res["x"].full().ravel(), res["lam_g"].full().ravel()
        final = (z, float(res["f"]), res["g"].full().ravel())
        # One linear KKT solve per interior-point iteration: reported as its QP iterations.
        return _finish(final, lam, lbg, ubg, status, n_iter, n_iter, self.tol_feas)


SOLVERS = {
    "sqp-osqp": lambda: Sqp(OsqpQp()),
    # OSQP at real-time-iteration tolerances: cheaper QPs, one more SQP iteration or so.
    "sqp-osqp-rti": lambda: Sqp(OsqpQp(eps_abs=1e-4, eps_rel=1e-4)),
    "sqp-qpoases": lambda: Sqp(ConicQp("qpoases")),
    "sqp-daqp": lambda: Sqp(DaqpQp()),
    "ipopt": Ipopt,
}


def make_solver(name: str):
    """A fresh solver by name: one of SOLVERS."""
    try:
        return SOLVERS[name]()
    except KeyError:
        raise ValueError(f"unknown solver {name!r}; choose one of {sorted(SOLVERS)}") from None
