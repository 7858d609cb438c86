"""Symbolic regression of a KPI: explicit formulas behind one estimator, two backends.

Backends: "operon" (pyoperon, C++ wheels, runs everywhere) and "pysr" (PySR,
only where a Julia runtime is on PATH; PySR downloads Julia on first import,
so its presence is detected with `shutil.which("julia")` and pysr is imported
only when chosen). Operators: + - * cos sin exp abs square and atan2(y, x);
pyoperon offers atan(x) but no atan2, so the operon backend uses atan instead.
The Pareto front (complexity, loss) is kept as sympy expressions with LaTeX.

A formula is chosen on validation data, not on its training loss, and is
rejected when it is no better there than predicting the training mean. It is
served with its inputs clipped to the training range (`formula_function`), so
a term that explodes off that range cannot: the caller flags such inputs as
out of domain (`out_of_range`).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, replace

import numpy as np
import sympy
from sklearn.base import BaseEstimator, RegressorMixin

from exampc.learning.region import out_of_range

OPERON_SYMBOLS = "add,sub,mul,atan,cos,sin,exp,abs,square,constant,variable"
PYSR_BINARY = ["+", "-", "*", "atan2(y, x) = atan(y, x)"]  # Julia's two-argument atan
PYSR_UNARY = ["cos", "sin", "exp", "abs", "square"]


class SymbolicError(RuntimeError):
    """A backend that cannot run here, or a formula that cannot be read."""


@dataclass(frozen=True)
class Formula:
    """One formula of the Pareto front: complexity (tree nodes), training MSE, expression,
    and its MSE on the validation runs (None when fitted without them; inf when not finite)."""

    complexity: int
    loss: float
    expression: sympy.Expr
    validation_mse: float | None = None

    @property
    def latex(self) -> str:
        """LaTeX for a reader: constants to 4 significant digits, feature names upright and
        whole (sympy would read the underscores of input_refv_error as nested subscripts)."""
        expr = self.expression.xreplace(
            {c: sympy.Float(c, 4) for c in self.expression.atoms(sympy.Float)}
        )
        names = {s: r"\mathrm{" + s.name.replace("_", r"\_") + "}" for s in expr.free_symbols}
        return sympy.latex(expr, symbol_names=names)

    def __str__(self) -> str:
        return str(self.expression)


def julia_available() -> bool:
    """True when a Julia runtime is on PATH (PySR can run without downloading one)."""
    return shutil.which("julia") is not None


def _symbols(names: tuple[str, ...]) -> dict[str, sympy.Symbol]:
    # real features: lets sympy fold Abs(x)**2 into x**2
    return {n: sympy.Symbol(n, real=True) for n in names}


def formula_function(expression: sympy.Expr, names: tuple[str, ...], lower=None, upper=None):
    """f(X) -> (n,) of a formula on (n, F) features, inputs clipped to [lower, upper] per feature.

    lower, upper: (F,) training range (None: no clipping). Clipping keeps a formula
    that explodes off its training range (exp, a high power) at its value on the
    range's edge: finite, and flagged by `out_of_range` where it applies.
    """
    compiled = sympy.lambdify(list(_symbols(names).values()), expression, "numpy")
    lo = None if lower is None else np.asarray(lower, dtype=float)
    hi = None if upper is None else np.asarray(upper, dtype=float)

    def function(X) -> np.ndarray:
        X = np.asarray(X, dtype=float).reshape(-1, len(names))
        if lo is not None:
            X = np.clip(X, lo, hi)
        with np.errstate(all="ignore"):
            out = compiled(*X.T)
        return np.broadcast_to(np.asarray(out, dtype=float), (len(X),)).copy()

    return function


def parse_formula(text: str, names: tuple[str, ...]) -> sympy.Expr:
    """A backend's infix string as a sympy expression (text written by the engine itself)."""
    local = {**_symbols(names), "abs": sympy.Abs, "atan": sympy.atan, "square": lambda a: a**2}
    local["atan2"] = sympy.atan2
    try:
        return sympy.sympify(text.replace("^", "**"), locals=local)
    except (sympy.SympifyError, SyntaxError, TypeError) as exc:
        raise SymbolicError(f"cannot read the formula {text!r}: {exc}") from exc


class SymbolicRegressor(RegressorMixin, BaseEstimator):
    """Formula y = f(X) by genetic programming, scikit-learn contract, single output.

    backend: "auto" (PySR if Julia is present, else operon), "operon" or "pysr".
    feature_names: symbol names of the columns of X (default x0, x1, ...).
    generations, population_size, max_length: the search budget. tolerance: the
    chosen formula is the simplest whose normalized MSE is within max(tolerance,
    1.5 x the best) — exact structure wins over a longer fit of noise. With
    validation data (`fit`'s X_val, y_val) that MSE is on them, normalized by the
    MSE of predicting the training mean there; without, it is the training loss
    over var y. `rejected_`: the chosen formula is no better than that mean
    (a constant, or an MSE at least the mean's) — its forecasts are not to be used.
    """

    def __init__(
        self,
        backend: str = "auto",
        feature_names: tuple[str, ...] | None = None,
        generations: int = 200,
        population_size: int = 500,
        max_length: int = 25,
        tolerance: float = 1e-4,
        random_state: int = 0,
    ):
        self.backend = backend
        self.feature_names = feature_names
        self.generations = generations
        self.population_size = population_size
        self.max_length = max_length
        self.tolerance = tolerance
        self.random_state = random_state

    def _backend(self) -> str:
        if self.backend == "auto":
            return "pysr" if julia_available() else "operon"
        if self.backend == "pysr" and not julia_available():
            raise SymbolicError(
                "backend 'pysr' needs a Julia runtime on PATH and none is here; "
                "use 'operon', or install Julia and `pip install \"exampc[pysr]\"`"
            )
        if self.backend not in ("operon", "pysr"):
            raise SymbolicError(f"backend must be 'auto', 'operon' or 'pysr', not {self.backend!r}")
        return self.backend

    def fit(self, X, y, X_val=None, y_val=None) -> SymbolicRegressor:
        X = np.asarray(X, dtype=float)
        y = np.asarray(y, dtype=float).ravel()
        names = tuple(self.feature_names or (f"x{i}" for i in range(X.shape[1])))
        if len(names) != X.shape[1]:
            raise SymbolicError(f"{len(names)} feature names for {X.shape[1]} columns")
        self.backend_ = self._backend()
        self.feature_names_ = names
        self.lower_, self.upper_ = X.min(axis=0), X.max(axis=0)
        front = self._front_operon(X, y, names) if self.backend_ == "operon" else None
        if front is None:
            front = self._front_pysr(X, y, names)
        if X_val is not None:
            X_val = np.asarray(X_val, dtype=float)
            y_val = np.asarray(y_val, dtype=float).ravel()
            front = [replace(f, validation_mse=self._mse(f, X_val, y_val)) for f in front]
            self.mean_mse_ = float(np.mean((y_val - y.mean()) ** 2))
        else:
            self.mean_mse_ = float(np.var(y))
        self.pareto_ = sorted(front, key=lambda f: (f.complexity, f.loss))
        errors = [self._error(f) for f in self.pareto_]
        scale = self.mean_mse_ or 1.0
        limit = max(self.tolerance, 1.5 * min(errors) / scale)
        chosen = next(i for i, e in enumerate(errors) if e / scale <= limit)
        self.formula_ = self.pareto_[chosen]
        constant = not self.formula_.expression.free_symbols
        self.rejected_ = bool(constant or not self._error(self.formula_) < self.mean_mse_)
        self.function_ = self._lambdify()
        self.n_features_in_ = X.shape[1]
        return self

    def _mse(self, formula: Formula, X, y) -> float:
        names, lo, hi = self.feature_names_, self.lower_, self.upper_
        pred = formula_function(formula.expression, names, lo, hi)(X)
        mse = float(np.mean((pred - y) ** 2))
        return mse if np.isfinite(mse) else np.inf

    @staticmethod
    def _error(formula: Formula) -> float:
        """What a formula is chosen by: validation MSE when there is one, else training loss."""
        return formula.loss if formula.validation_mse is None else formula.validation_mse

    def validation_summary(self) -> dict:
        """The chosen formula's selection MSE, the mean predictor's, and whether it is rejected."""
        error, mean = self._error(self.formula_), self.mean_mse_
        on = "validation" if self.formula_.validation_mse is not None else "training"
        summary = {
            "selected_on": on,
            "selection_mse": error,
            "mean_selection_mse": mean,
            "rejected": self.rejected_,
        }
        if self.rejected_:
            summary["rejection"] = (
                f"the formula's {on} MSE {error:.4g} is no better than the "
                f"{mean:.4g} of predicting the training mean: do not use its forecasts"
            )
        return summary

    def out_of_range(self, X) -> np.ndarray:
        """(n,) True where a feature is outside the training range (its input is clipped)."""
        return out_of_range(X, self.lower_, self.upper_)

    def _lambdify(self):
        # artifacts written before the training range was kept are served unclipped
        lo, hi = getattr(self, "lower_", None), getattr(self, "upper_", None)
        return formula_function(self.formula_.expression, self.feature_names_, lo, hi)

    def __getstate__(self):
        # the compiled formula is rebuilt from the sympy expression on unpickling
        return {k: v for k, v in self.__dict__.items() if k != "function_"}

    def __setstate__(self, state):
        self.__dict__.update(state)
        if "formula_" in state:
            self.function_ = self._lambdify()

    def _front_operon(self, X, y, names) -> list[Formula]:
        from pyoperon.sklearn import SymbolicRegressor as Operon

        engine = Operon(
            allowed_symbols=OPERON_SYMBOLS,
            objectives=["r2", "length"],
            generations=self.generations,
            population_size=self.population_size,
            max_length=self.max_length,
            max_evaluations=self.generations * self.population_size * 2,
            random_state=self.random_state,
            n_threads=1,
        ).fit(X, y)
        front = []
        for sol in engine.pareto_front_:
            text = engine.get_model_string(sol["tree"], 8, names=list(names))
            loss = float(sol["mean_squared_error"])
            front.append(Formula(int(sol["complexity"]), loss, parse_formula(text, names)))
        return front

    def _front_pysr(self, X, y, names) -> list[Formula]:
        try:
            import pysr  # only here: its import needs Julia
        except ImportError as exc:
            raise SymbolicError(
                f"backend 'pysr' needs PySR: `pip install \"exampc[pysr]\"` ({exc})"
            ) from exc

        engine = pysr.PySRRegressor(
            binary_operators=PYSR_BINARY,
            unary_operators=PYSR_UNARY,
            extra_sympy_mappings={"atan2": sympy.atan2},
            niterations=self.generations,
            population_size=self.population_size,
            maxsize=self.max_length,
            random_state=self.random_state,
            deterministic=True,
            parallelism="serial",
            progress=False,
        ).fit(X, y, variable_names=list(names))
        eqs = engine.equations_
        return [
            Formula(int(c), float(loss), parse_formula(str(e), names))
            for c, loss, e in zip(eqs["complexity"], eqs["loss"], eqs["sympy_format"], strict=True)
        ]

    def predict(self, X) -> np.ndarray:
        """The chosen formula on X (n, F), each feature clipped to its training range."""
        return self.function_(X)
