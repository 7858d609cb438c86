"""Neural approximate NMPC (PyTorch, CPU): dense 256 -> dense 128 -> reshape -> LSTM 64 -> output.

Trained with loss="mse" on normalized coefficients, or loss="resafe": MSE +
gamma * L_RESAFE, the regional-hull penalty of `exampc.hull.resafe_penalty`
evaluated on the de-normalized predicted coefficients (physical units).

L_RESAFE needs no labels, only the bounds: besides each batch, it is also
evaluated on label-free inputs between training instances (`augment`), so the
net learns to keep the bounds where it has no NMPC plan to imitate, which is
where held-out runs lie. On the training inputs alone the net keeps the bounds
there and nowhere else (measured on the AVP campaigns of bench/bench_learning.py:
no violation on training runs, many on test runs).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from sklearn.base import BaseEstimator, RegressorMixin
from torch import nn

from exampc.hull import hull_matrices
from exampc.learning.dataset import Normalizer
from exampc.learning.plan import PlanSpace
from exampc.spline import SplineLayout


class _SequenceNet(nn.Module):
    """Dense layers, then the 128-vector fed at every step of a sequence of length `steps`
    (one step per variable and section), an LSTM over it and a linear read-out per step."""

    def __init__(self, n_in: int, hidden: tuple[int, int], lstm: int, steps: int, per_step: int):
        super().__init__()
        self.steps = steps
        self.dense = nn.Sequential(
            nn.Linear(n_in, hidden[0]), nn.ReLU(), nn.Linear(hidden[0], hidden[1]), nn.ReLU()
        )
        self.lstm = nn.LSTM(hidden[1], lstm, batch_first=True)
        self.out = nn.Linear(lstm, per_step)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.dense(x).unsqueeze(1).expand(-1, self.steps, -1)
        seq, _ = self.lstm(h)
        return self.out(seq).reshape(len(x), -1)


class _Projected(nn.Module):
    """A net whose normalized outputs are projected onto a `PlanSpace` (an affine map in the
    normalized spaces: z' = z M^T + b + x_f A), so that training sees the plans served."""

    def __init__(self, net: nn.Module, plan: PlanSpace, x_norm: Normalizer, y_norm: Normalizer):
        super().__init__()
        self.net = net
        full, added = plan.explain_maps()
        scale, center = y_norm.scale_, y_norm.center_
        feats = sorted(added)
        # physical y = z scale + center; y' = full y + sum_f x_f a_f; z' = (y' - center) / scale
        maps = {
            "m": (full * scale[None, :]) / scale[:, None],
            "b": (full @ center - center) / scale,
            "a": np.array([added[f][0] / scale for f in feats]).reshape(len(feats), len(scale)),
            "x_scale": x_norm.scale_[feats],
            "x_center": x_norm.center_[feats],
        }
        for name, value in maps.items():  # derived from the plan: not part of the state_dict
            self.register_buffer(name, torch.as_tensor(value, dtype=torch.float32), False)
        self.feats = feats

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.net(x) @ self.m.T + self.b
        if self.feats:
            z = z + (x[:, self.feats] * self.x_scale + self.x_center) @ self.a
        return z


def resafe_penalty_torch(
    coefs: torch.Tensor,
    hull: torch.Tensor,
    lower: torch.Tensor,
    upper: torch.Tensor,
    eps_tol=0.0,
    unit: torch.Tensor | None = None,
) -> torch.Tensor:
    """L_RESAFE per instance of coefs (B, V, S, M + 1), as `exampc.hull.resafe_penalty`.

    hull: (K, M + 1, M + 1) matrices C^k; lower, upper: (V,), +-inf where unbounded.
    unit: (V,) if given, each variable's exceedance is divided by it (per-bound scaling).
    """
    points = torch.einsum("kij,bvsj->bvski", hull, coefs)
    lo_env, hi_env = points.min(dim=-1).values, points.max(dim=-1).values
    has_hi, has_lo = torch.isfinite(upper), torch.isfinite(lower)
    hi = torch.where(has_hi, upper, 0.0)[None, :, None, None]
    lo = torch.where(has_lo, lower, 0.0)[None, :, None, None]
    over = torch.relu(hi_env - hi - eps_tol) * has_hi[None, :, None, None]
    under = torch.relu(lo - lo_env - eps_tol) * has_lo[None, :, None, None]
    excess = over + under
    if unit is not None:
        excess = excess / unit[None, :, None, None]
    return excess.sum(dim=(1, 2, 3))


def bound_units(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Per variable, half the width of its bounds (1 where a side is unbounded)."""
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    half = 0.5 * (upper - lower)
    return np.where(np.isfinite(half) & (half > 0), half, 1.0)


class SequenceNet(RegressorMixin, BaseEstimator):
    """Approximate NMPC net: features (n, F) -> flattened OL coefficients (n, V*S*(M+1)).

    loss: "mse" or "resafe". gamma: weight of L_RESAFE (paper: 1). eps_tol:
    violation tolerance in the variables' units. layout, lower, upper: the
    spline layout and per-variable bounds; required for "resafe", and they set
    the sequence length (one LSTM step per variable and section). Training is
    seeded and deterministic on CPU; the epoch with the lowest validation loss is kept.

    For "resafe" only (margin=0, augment=0 is the paper's loss): margin: the
    penalty acts from this fraction of each variable's half bound width inside
    the bounds (the MSE pulls plans that sit on a bound onto it; the penalty
    then holds them just inside rather than half of them just outside).
    augment: per labelled instance of a batch, this many label-free inputs on
    which L_RESAFE is also evaluated: random convex combinations of two
    training inputs plus Gaussian noise of std `noise` (in the [-1, 1] feature
    space). scaled: divide each variable's exceedance by its half bound width.
    warmup: the fraction of the epochs over which gamma ramps linearly from 0.
    plan: the `PlanSpace` of the outputs: the net is trained on its outputs projected onto
    it (the MSE and L_RESAFE see the plans served), and its normalization weighs the outputs.
    The batches are the same as for "mse" with the same random_state.
    Defaults chosen with bench/bench_learning.py --resafe-only, 100 epochs, on AVP
    campaigns (scenarios x s, seed): violating test instances (coefficient MSE)
    of the MSE net / the paper's loss (margin=0, augment=0) / these defaults:
      8 x 10 s, 11 (the test suite's):  168 (0.227) /  43 (0.217) / 0 (0.201)
     12 x 15 s,  0 (the bench's):        32 (0.094) /   0 (0.102) / 0 (0.098)
     10 x 20 s,  7:                      88 (0.178) / 106 (0.163) / 7 (0.162)
    and, not used to choose, 30 x 15 s, 0:  40 (0.029) / 0 (0.044) / 0 (0.030).
    Tried and not taken: scaled (74 and 122 on 10 x 20 s), gamma = 10 with the
    margin and no label-free inputs (17 on 10 x 20 s, MSE 0.108 on 12 x 15 s),
    warmup = 0.3 (MSE 0.188 on the suite's campaign, but 9 on 10 x 20 s).
    """

    def __init__(
        self,
        loss: str = "mse",
        gamma: float = 1.0,
        eps_tol: float = 0.0,
        layout: SplineLayout | None = None,
        lower=None,
        upper=None,
        hidden: tuple[int, int] = (256, 128),
        lstm_units: int = 64,
        epochs: int = 200,
        batch_size: int = 256,
        learning_rate: float = 1e-3,
        random_state: int = 0,
        scaled: bool = False,
        margin: float = 0.05,
        augment: float = 1.0,
        noise: float = 0.3,
        warmup: float = 0.0,
        plan: PlanSpace | None = None,
    ):
        self.loss = loss
        self.gamma = gamma
        self.eps_tol = eps_tol
        self.layout = layout
        self.lower = lower
        self.upper = upper
        self.hidden = hidden
        self.lstm_units = lstm_units
        self.epochs = epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.random_state = random_state
        self.scaled = scaled
        self.margin = margin
        self.augment = augment
        self.noise = noise
        self.warmup = warmup
        self.plan = plan

    # -- structure ------------------------------------------------------------
    def _steps(self, n_out: int) -> int:
        if self.layout is None:
            return 1
        m1 = self.layout.order + 1
        if n_out % m1:
            raise ValueError(f"{n_out} outputs do not split into series of order+1 = {m1}")
        return n_out // m1

    def _build(self, n_in: int, n_out: int) -> nn.Module:
        """The net; with a plan, its outputs projected (needs the fitted normalizers)."""
        steps = self._steps(n_out)
        net = _SequenceNet(n_in, tuple(self.hidden), self.lstm_units, steps, n_out // steps)
        return net if self.plan is None else _Projected(net, self.plan, self.x_norm_, self.y_norm_)

    def _penalty_terms(self, n_out: int):
        if self.loss == "mse":
            return None
        if self.loss != "resafe":
            raise ValueError(f"loss must be 'mse' or 'resafe', got {self.loss!r}")
        if self.layout is None or self.lower is None or self.upper is None:
            raise ValueError("loss='resafe' needs layout, lower and upper (bounds per variable)")
        lower = torch.as_tensor(np.asarray(self.lower, dtype=float), dtype=torch.float32)
        upper = torch.as_tensor(np.asarray(self.upper, dtype=float), dtype=torch.float32)
        shape = (len(lower), self.layout.n_sections, self.layout.order + 1)
        if int(np.prod(shape)) != n_out:
            raise ValueError(f"{n_out} outputs do not match {len(lower)} bounded variables")
        hull = torch.as_tensor(np.array(hull_matrices(self.layout)), dtype=torch.float32)
        scale = torch.as_tensor(self.y_norm_.scale_, dtype=torch.float32)
        center = torch.as_tensor(self.y_norm_.center_, dtype=torch.float32)
        unit = torch.as_tensor(bound_units(self.lower, self.upper), dtype=torch.float32)
        inset = self.margin * unit
        terms = {"hull": hull, "lower": lower + inset, "upper": upper - inset}
        terms.update(scale=scale, center=center, shape=shape)
        terms["unit"] = unit if self.scaled else None
        return terms

    def _penalty(self, pred: torch.Tensor, terms: dict) -> torch.Tensor:
        """L_RESAFE per instance of normalized predictions (B, O)."""
        coefs = (pred * terms["scale"] + terms["center"]).reshape(len(pred), *terms["shape"])
        return resafe_penalty_torch(
            coefs, terms["hull"], terms["lower"], terms["upper"], self.eps_tol, terms["unit"]
        )

    def _loss(
        self, pred: torch.Tensor, target: torch.Tensor, terms, gamma=None, extra=None
    ) -> tuple[torch.Tensor, ...]:
        """Total, MSE and L_RESAFE (mean per instance, over pred and the label-free `extra`)."""
        mse = ((pred - target) ** 2).mean()
        if terms is None:
            return mse, mse, torch.zeros(())
        pen = self._penalty(pred if extra is None else torch.cat([pred, extra]), terms).mean()
        return mse + (self.gamma if gamma is None else gamma) * pen, mse, pen

    def _gamma(self, epoch: int) -> float:
        ramp = self.warmup * self.epochs
        return self.gamma if ramp <= 0 else self.gamma * min(1.0, epoch / ramp)

    def _label_free(self, xt: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
        """n inputs between random pairs of training inputs, plus noise."""
        i = torch.randint(len(xt), (n,), generator=gen)
        j = torch.randint(len(xt), (n,), generator=gen)
        lam = torch.rand(n, 1, generator=gen)
        x = lam * xt[i] + (1.0 - lam) * xt[j]
        if self.noise > 0:
            x = x + self.noise * torch.randn(x.shape, generator=gen)
        return x

    # -- estimator contract -----------------------------------------------------
    def fit(
        self,
        X,
        Y,
        X_val=None,
        Y_val=None,
        progress: Callable[[int, int, float], None] | None = None,
    ) -> SequenceNet:
        """Train for `epochs`; progress(epoch, epochs, validation or training loss) if given."""
        Y = np.asarray(Y, dtype=float)
        self.x_norm_ = Normalizer().fit(X)
        self.y_norm_ = Normalizer(None if self.plan is None else self.plan.output_groups()).fit(Y)
        xt = torch.as_tensor(self.x_norm_.transform(X), dtype=torch.float32)
        yt = torch.as_tensor(self.y_norm_.transform(Y), dtype=torch.float32)
        has_val = X_val is not None and len(X_val) > 0
        if has_val:
            xv = torch.as_tensor(self.x_norm_.transform(X_val), dtype=torch.float32)
            yv = torch.as_tensor(self.y_norm_.transform(Y_val), dtype=torch.float32)
        terms = self._penalty_terms(Y.shape[1])
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.random_state)
            net = self._build(xt.shape[1], yt.shape[1])
            gen = torch.Generator().manual_seed(self.random_state)
            gen_free = torch.Generator().manual_seed(self.random_state + 1)
            augment = self.augment if terms is not None else 0.0
            opt = torch.optim.Adam(net.parameters(), lr=self.learning_rate)
            best, best_state, history = np.inf, None, []
            for epoch in range(self.epochs):
                net.train()
                gamma = self._gamma(epoch)
                for idx in torch.randperm(len(xt), generator=gen).split(self.batch_size):
                    opt.zero_grad()
                    n_free = round(augment * len(idx))
                    if n_free:
                        out = net(torch.cat([xt[idx], self._label_free(xt, n_free, gen_free)]))
                        pred, extra = out[: len(idx)], out[len(idx) :]
                    else:
                        pred, extra = net(xt[idx]), None
                    total, _, _ = self._loss(pred, yt[idx], terms, gamma, extra)
                    total.backward()
                    opt.step()
                net.eval()
                with torch.no_grad():
                    xs, ys = (xv, yv) if has_val else (xt, yt)
                    total, mse, pen = (float(v) for v in self._loss(net(xs), ys, terms))
                history.append((total, mse, pen))
                if total < best:
                    best = total
                    best_state = {k: v.clone() for k, v in net.state_dict().items()}
                if progress is not None:
                    progress(epoch + 1, self.epochs, total)
        net.load_state_dict(best_state)
        net.eval()
        self.net_ = net
        self.history_ = np.array(history)  # per epoch: total loss, MSE, L_RESAFE
        self.n_features_in_ = xt.shape[1]
        self.n_outputs_ = yt.shape[1]
        return self

    def predict_normalized(self, X) -> np.ndarray:
        """Outputs in the normalized [-1, 1] space of the training data, (n, O)."""
        xt = torch.as_tensor(self.x_norm_.transform(X), dtype=torch.float32)
        with torch.no_grad():
            return self.net_(xt).double().numpy()

    def predict(self, X) -> np.ndarray:
        out = self.y_norm_.inverse_transform(self.predict_normalized(X))
        # the net's plans are projected already (in float32): once more, exactly
        return out if self.plan is None else self.plan.reproject(out, X)
