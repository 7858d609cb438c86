"""Accuracy of an approximate NMPC or a KPI monitor on held-out (test) runs."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from exampc.hull import dense_violation
from exampc.learning.dataset import Dataset, Normalizer
from exampc.spline import decode


def skill(mse: np.ndarray | float, mse_mean: np.ndarray | float) -> np.ndarray | float:
    """Skill against the mean predictor, 1 - MSE / MSE(mean), elementwise.

    mse_mean is the error of predicting the training runs' mean on the same
    instances. 1 is perfect, 0 is no better than that constant, < 0 is worse. An
    output the mean predicts exactly (mse_mean 0) has skill 1 if it is matched
    exactly and -inf otherwise.
    """
    mse, mse_mean = np.asarray(mse, dtype=float), np.asarray(mse_mean, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(
            mse_mean > 0,
            1.0 - mse / np.where(mse_mean > 0, mse_mean, 1.0),
            np.where(mse > 0, -np.inf, 1.0),
        )
    return float(out) if out.ndim == 0 else out


# A plan coefficient whose training spread is under this share of the largest of its
# variable's is constant to the metrics (scale 1, in units). On the demo's racing laps the
# drive sits at its bound on the second section, within the solver's tolerance: t_r's and
# throttle_rate's coefficients there spread 3e-6-1.2e-4 of their variables' largest (the
# next is 0.12), and weighed by those spreads the warm-started forest's errors of 3e-4-3e-3
# on them made its pooled skill -709 (per variable 0.990; with this rule 0.983). AVP's
# smallest share on the demo's campaigns is 3e-3.
CONSTANT_SHARE = 1e-3


@dataclass(frozen=True)
class TrajectoryMetrics:
    """How close predicted OL plans are to the NMPC's, and whether they keep the bounds.

    coef_mse: MSE of the coefficients normalized by the training normalizer
    (per coefficient; one that hardly spreads in the training runs, under CONSTANT_SHARE
    of its variable's largest, in units). coef_mse_variable: the same with one scale per variable
    (the largest of its coefficients'), where a small high-order term weighs by
    its size. rmse: variable -> RMSE of the decoded trajectory over the
    horizon, in the variable's units. violating: instances whose decoded plan
    leaves a bound somewhere on dense samples; violation_max / violation_mean:
    largest and mean exceedance over violating instances and variables (units
    of each variable). nmpc_violating: the same count for the NMPC's own plans.
    Skill (1 - MSE / MSE of the training runs' mean, see `skill`; None without
    that mean): skill pooled over the per-coefficient normalized outputs,
    skill_variable the same per variable normalized, skill_by_output per
    coefficient, skill_by_order per Legendre order ("0", ...) and
    skill_by_variable per variable (both pooled, per coefficient normalized),
    rmse_skill per variable of the decoded trajectory in units.
    """

    instances: int
    coef_mse: float
    rmse: dict[str, float]
    violating: int
    violation_max: float
    violation_mean: float
    nmpc_violating: int
    coef_mse_variable: float = float("nan")
    skill: float | None = None
    skill_variable: float | None = None
    skill_by_output: dict[str, float] | None = None
    skill_by_order: dict[str, float] | None = None
    skill_by_variable: dict[str, float] | None = None
    rmse_skill: dict[str, float] | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def _decoded_error(data: Dataset, Y_pred: np.ndarray, samples_per_section: int) -> np.ndarray:
    """Decoded plan minus the NMPC's over the horizon, (n, V, samples), in units."""
    layout = data.layout
    t = np.linspace(0.0, layout.horizon, samples_per_section * layout.n_sections + 1)
    return decode(layout, data.coefs(Y_pred), t) - decode(layout, data.coefs(), t)


def _figure(value) -> float | None:
    """A stored figure: a float, or None where it is not finite (JSON has no inf)."""
    return float(value) if np.isfinite(value) else None


def _skills(data: Dataset, nerr: np.ndarray, nerr_mean: np.ndarray, rmse, rmse_mean) -> dict:
    """The skill fields of TrajectoryMetrics from normalized errors (n, O) of the prediction
    and of the mean, and the decoded RMSEs (V,) of both."""
    mse, mse_mean = np.mean(nerr**2, axis=0), np.mean(nerr_mean**2, axis=0)
    shape = (len(data.variables), data.layout.n_sections, data.layout.order + 1)
    by, by_mean = mse.reshape(shape), mse_mean.reshape(shape)
    per_output = skill(mse, mse_mean)
    return {
        "skill": _figure(skill(mse.sum(), mse_mean.sum())),
        "skill_by_output": {
            n: _figure(v) for n, v in zip(data.output_names, per_output, strict=True)
        },
        "skill_by_order": {
            str(j): _figure(skill(by[..., j].sum(), by_mean[..., j].sum())) for j in range(shape[2])
        },
        "skill_by_variable": {
            v: _figure(skill(by[i].sum(), by_mean[i].sum())) for i, v in enumerate(data.variables)
        },
        "rmse_skill": {
            v: _figure(skill(r**2, m**2))
            for v, r, m in zip(data.variables, rmse, rmse_mean, strict=True)
        },
    }


def trajectory_metrics(
    data: Dataset,
    Y_pred: np.ndarray,
    y_norm: Normalizer,
    Y_mean: np.ndarray | None = None,
    samples_per_section: int = 50,
) -> TrajectoryMetrics:
    """Metrics of predicted outputs Y_pred (n, O) against data.Y, for a trajectory dataset.

    Y_mean: (O,) the training runs' mean outputs, for skill (None: no skill figures).
    """
    Y_pred = np.asarray(Y_pred, dtype=float)
    layout = data.layout
    groups = np.repeat(np.arange(len(data.variables)), layout.n_coef)
    # one scale per variable, the largest of its coefficients'
    largest = np.array([y_norm.scale_[groups == g].max() for g in groups])
    # Per coefficient, a coefficient that spreads under CONSTANT_SHARE of its variable's
    # largest counts as constant (scale 1, as `Normalizer` takes a constant column).
    per_coef = np.where(y_norm.scale_ < CONSTANT_SHARE * largest, 1.0, y_norm.scale_)
    nerr = (Y_pred - data.Y) / per_coef
    scaled = per_coef / largest
    rmse = np.sqrt(np.mean(_decoded_error(data, Y_pred, samples_per_section) ** 2, axis=(0, 2)))
    lo, hi = data.bound_arrays()
    viol = dense_violation(layout, data.coefs(Y_pred), lo, hi, samples_per_section)
    ref = dense_violation(layout, data.coefs(), lo, hi, samples_per_section)
    mags = viol.magnitude[viol.violated]
    skills = {}
    if Y_mean is not None:
        mean = np.tile(np.asarray(Y_mean, dtype=float), (len(data), 1))
        nerr_mean = (mean - data.Y) / per_coef
        err_mean = _decoded_error(data, mean, samples_per_section)
        rmse_mean = np.sqrt(np.mean(err_mean**2, axis=(0, 2)))
        skills = _skills(data, nerr, nerr_mean, rmse, rmse_mean)
        skills["skill_variable"] = _figure(
            skill(
                np.sum(np.mean((nerr * scaled) ** 2, axis=0)),
                np.sum(np.mean((nerr_mean * scaled) ** 2, axis=0)),
            )
        )
    return TrajectoryMetrics(
        instances=len(data),
        coef_mse=float(np.mean(nerr**2)),
        rmse={v: float(r) for v, r in zip(data.variables, rmse, strict=True)},
        violating=viol.count,
        violation_max=float(mags.max()) if mags.size else 0.0,
        violation_mean=float(mags.mean()) if mags.size else 0.0,
        nmpc_violating=ref.count,
        coef_mse_variable=float(np.mean((nerr * scaled) ** 2)),
        **skills,
    )


# KPIs with heavy right tails (a few failing solves of 10x the median): scored, and
# forecast by the monitors, in log space, where those few do not swamp the squared error
LOG_KPIS = ("kpi_solve_time", "kpi_solve_cpu", "kpi_sqp_iter", "kpi_qp_iter")


def log_shift(Y_train: np.ndarray) -> np.ndarray:
    """Per column, the offset s of log(y + s): 1 % of the training median (a zero stays finite)."""
    med = np.median(np.abs(np.asarray(Y_train, dtype=float)), axis=0)
    return np.where(med > 0, 0.01 * med, 1e-9)


def to_log(Y: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """log(Y + shift); values below zero (no time or count is) clip to zero first."""
    return np.log(np.maximum(np.asarray(Y, dtype=float), 0.0) + shift)


@dataclass(frozen=True)
class KpiMetrics:
    """Per KPI on the test runs, against the mean of the training runs.

    normalized_mse: MSE in the normalized [-1, 1] space of the training data;
    rmse: in units. skill_by_output: 1 - MSE / MSE(mean) in the KPI's scoring
    space: log(y + s) for the heavy-tailed `log_outputs` (solve times,
    iterations; mean = the training runs' mean of the log), units otherwise.
    skill: the normalized outputs pooled, 1 - sum MSE / sum MSE(mean), in those
    spaces. skill_in_units_by_output: every KPI scored in units, for reference.
    """

    instances: int
    normalized_mse: dict[str, float]
    rmse: dict[str, float]
    skill: float
    skill_by_output: dict[str, float]
    skill_in_units_by_output: dict[str, float]
    log_outputs: list[str]

    def to_dict(self) -> dict:
        return asdict(self)


def kpi_metrics(
    data: Dataset, Y_pred: np.ndarray, y_norm: Normalizer, Y_train: np.ndarray
) -> KpiMetrics:
    """Metrics of predicted KPIs Y_pred (n, O) against data.Y; Y_train: the training runs' KPIs."""
    Y_pred = np.asarray(Y_pred, dtype=float).reshape(len(data), -1)
    Y_train = np.asarray(Y_train, dtype=float).reshape(-1, Y_pred.shape[1])
    names = data.output_names
    nerr = y_norm.transform(Y_pred) - y_norm.transform(data.Y)
    err = Y_pred - data.Y
    mean = np.broadcast_to(Y_train.mean(axis=0), data.Y.shape)
    mse_units = np.mean(nerr**2, axis=0)
    mean_units = np.mean((y_norm.transform(mean) - y_norm.transform(data.Y)) ** 2, axis=0)
    logged = np.array([n in LOG_KPIS for n in names], dtype=bool)
    mse, mse_mean = mse_units.copy(), mean_units.copy()
    if logged.any():
        shift = log_shift(Y_train[:, logged])
        log_train = to_log(Y_train[:, logged], shift)
        log_norm = Normalizer().fit(log_train)
        log_true = log_norm.transform(to_log(data.Y[:, logged], shift))
        log_pred = log_norm.transform(to_log(Y_pred[:, logged], shift))
        log_mean = log_norm.transform(log_train.mean(axis=0))
        mse[logged] = np.mean((log_pred - log_true) ** 2, axis=0)
        mse_mean[logged] = np.mean((log_mean - log_true) ** 2, axis=0)

    def per_output(values) -> dict[str, float]:
        return {n: float(v) for n, v in zip(names, np.atleast_1d(values), strict=True)}

    return KpiMetrics(
        instances=len(data),
        normalized_mse=per_output(mse_units),
        rmse=per_output(np.sqrt(np.mean(err**2, axis=0))),
        skill=float(skill(mse.sum(), mse_mean.sum())),
        skill_by_output=per_output(skill(mse, mse_mean)),
        skill_in_units_by_output=per_output(skill(mse_units, mean_units)),
        log_outputs=[n for n, lg in zip(names, logged, strict=True) if lg],
    )
