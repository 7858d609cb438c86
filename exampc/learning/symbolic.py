"""Symbolic regression of a KPI: explicit formulas behind one estimator, two backends.

Backends: "operon" (pyoperon, C++ wheels, runs everywhere) and "pysr" (PySR,
only where a Julia runtime is on PATH; PySR downloads Julia on first import,
so its presence is detected with `shutil.which("julia")` and pysr is imported
only when chosen). Operators: + - * cos sin exp abs square and atan2(y, x);
pyoperon offers atan(x) but no atan2, so the operon backend uses atan instead.
The Pareto front (complexity, loss) is kept as sympy expressions with LaTeX.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass

import numpy as np
import sympy
from sklearn.base import BaseEstimator, RegressorMixin

OPERON_SYMBOLS = "add,sub,mul,atan,cos,sin,exp,abs,square,constant,variable"
PYSR_BINARY = ["+", "-", "*", "atan2(y, x) = atan(y, x)"]  # Julia's two-argument atan
PYSR_UNARY = ["cos", "sin", "exp", "abs", "square"]


class SymbolicError(RuntimeError):
    """A backend that cannot run here, or a formula that cannot be read."""


@dataclass(frozen=True)
class Formula:
    """One formula of the Pareto front: complexity (tree nodes), training MSE, expression."""

    complexity: int
    loss: float
    expression: sympy.Expr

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


def _parse(text: str, names: tuple[str, ...]) -> sympy.Expr:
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
    chosen formula is the simplest whose normalized MSE (MSE / var y) is within
    max(tolerance, 1.5 x the best) — exact structure wins over a longer fit of noise.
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
            raise SymbolicError("backend 'pysr' needs a Julia runtime on PATH; use 'operon'")
        if self.backend not in ("operon", "pysr"):
            raise SymbolicError(f"backend must be 'auto', 'operon' or 'pysr', not {self.backend!r}")
        return self.backend

    def fit(self, X, y) -> SymbolicRegressor:
        X = np.asarray(X, dtype=float)
        y = np.asarray(y, dtype=float).ravel()
        names = tuple(self.feature_names or (f"x{i}" for i in range(X.shape[1])))
        if len(names) != X.shape[1]:
            raise SymbolicError(f"{len(names)} feature names for {X.shape[1]} columns")
        self.backend_ = self._backend()
        front = self._front_operon(X, y, names) if self.backend_ == "operon" else None
        if front is None:
            front = self._front_pysr(X, y, names)
        self.pareto_ = sorted(front, key=lambda f: (f.complexity, f.loss))
        var = float(np.var(y)) or 1.0
        best = min(f.loss for f in self.pareto_) / var
        limit = max(self.tolerance, 1.5 * best)
        self.formula_ = next(f for f in self.pareto_ if f.loss / var <= limit)
        self.feature_names_ = names
        self.function_ = self._lambdify()
        self.n_features_in_ = X.shape[1]
        return self

    def _lambdify(self):
        symbols = list(_symbols(self.feature_names_).values())
        return sympy.lambdify(symbols, self.formula_.expression, "numpy")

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
            front.append(Formula(int(sol["complexity"]), loss, _parse(text, names)))
        return front

    def _front_pysr(self, X, y, names) -> list[Formula]:
        import pysr  # only here: its import needs Julia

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
            Formula(int(c), float(loss), _parse(str(e), names))
            for c, loss, e in zip(eqs["complexity"], eqs["loss"], eqs["sympy_format"], strict=True)
        ]

    def predict(self, X) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        out = self.function_(*X.T)
        return np.broadcast_to(np.asarray(out, dtype=float), (len(X),)).copy()
