"""The "unknown" subsystem: true dynamics used only by data collection and the simulator.

A subsystem of the paper (eq. ``final_subsys``) reads

    x_i' = f_i(x_i) + B_i u_i + D_i w_i + B_i gamma_i(x_i, t),

with a matched perturbation ``E_i = B_i gamma_i`` bounded by ``|gamma_i| <= Gamma_i`` (eq. ``Gamma``).
Nothing under :mod:`ddism_lab.design` may import this module: the designer never sees the plant.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from ddism_lab.expressions import Expression, compile_expressions

__all__ = ["PlantError", "PlantSpec", "Plant", "paper_plant_spec"]


def _as_real(X) -> np.ndarray:
    """``X`` as a float64 array, or as ``np.longdouble`` when it already is one."""
    X = np.asarray(X)
    return X if X.dtype == np.longdouble else np.asarray(X, dtype=float)


from ddism_lab.errors import PlantError  # noqa: E402 - defined in ddism_lab.errors


@dataclass(frozen=True)
class PlantSpec:
    """Plain-data description of a subsystem's true dynamics (picklable, JSON-able).

    Parameters
    ----------
    f : sequence of str
        One expression per state for the drift ``f_i(x)`` in the variables ``x1..xn``.
    B : array_like, shape (n_states, n_inputs)
        True input matrix ``B_i``.
    gamma : sequence of str
        One expression per input for the matched perturbation ``gamma_i(x, t)``
        in the variables ``x1..xn, t``.
    gamma_bound : float
        Known bound ``Gamma_i^sup`` on ``|gamma_i|`` (Assumption 1).
    name : str
        Label of the plant class.
    """

    f: tuple[str, ...]
    B: tuple[tuple[float, ...], ...]
    gamma: tuple[str, ...]
    gamma_bound: float
    name: str = "plant"
    key: str = field(default="plant", compare=False)

    def __post_init__(self) -> None:
        f = tuple(str(s) for s in self.f)
        object.__setattr__(self, "f", f)
        try:
            B = np.asarray(self.B, dtype=float)
        except (TypeError, ValueError) as exc:
            raise PlantError(f"{self.key}.B must be a numeric matrix: {exc}") from None
        if B.ndim == 1:
            B = B[:, None]
        if B.ndim != 2 or B.shape[0] != len(f) or B.shape[1] < 1:
            raise PlantError(
                f"{self.key}.B has shape {B.shape} but {self.key}.f has {len(f)} entries: "
                f"B must be (n_states, n_inputs) = ({len(f)}, m) with m >= 1"
            )
        if not np.all(np.isfinite(B)):
            raise PlantError(f"{self.key}.B contains NaN or inf")
        object.__setattr__(self, "B", tuple(tuple(float(v) for v in row) for row in B))
        gamma = tuple(str(s) for s in self.gamma)
        if len(gamma) != B.shape[1]:
            raise PlantError(
                f"{self.key}.gamma has {len(gamma)} entries but B has {B.shape[1]} input(s): "
                "give one perturbation expression per input (matched perturbation B gamma)"
            )
        object.__setattr__(self, "gamma", gamma)
        gb = float(self.gamma_bound)
        if not np.isfinite(gb) or gb < 0:
            raise PlantError(
                f"{self.key}.gamma_bound must be a finite number >= 0, got {self.gamma_bound!r}"
            )
        object.__setattr__(self, "gamma_bound", gb)

    @property
    def n_states(self) -> int:
        """Number of states ``n_i``."""
        return len(self.f)

    @property
    def n_inputs(self) -> int:
        """Number of inputs ``m_i``."""
        return len(self.B[0])

    def to_dict(self) -> dict:
        """Plain JSON-able form."""
        return {
            "name": self.name,
            "f": list(self.f),
            "B": [list(r) for r in self.B],
            "gamma": list(self.gamma),
            "gamma_bound": self.gamma_bound,
        }

    @classmethod
    def from_config(cls, cfg: Mapping, *, key: str = "plant") -> PlantSpec:
        """Build from a config mapping with keys ``f, B, gamma, gamma_bound[, name]``."""
        missing = [k for k in ("f", "B", "gamma", "gamma_bound") if k not in cfg]
        if missing:
            raise PlantError(f"{key} is missing {missing}; a plant needs f, B, gamma, gamma_bound")
        f = cfg["f"]
        gamma = cfg["gamma"]
        if isinstance(f, str) or not isinstance(f, Sequence):
            raise PlantError(f"{key}.f must be a list of expression strings, one per state")
        if isinstance(gamma, str):
            gamma = [gamma]
        return cls(
            f=tuple(f),
            B=tuple(tuple(r) if isinstance(r, Sequence) else (r,) for r in cfg["B"]),
            gamma=tuple(gamma),
            gamma_bound=cfg["gamma_bound"],
            name=str(cfg.get("name", "plant")),
            key=key,
        )


def paper_plant_spec() -> PlantSpec:
    """The paper's nonlinear subsystem (eq. ``ex1`` without coupling).

    Examples
    --------
    >>> spec = paper_plant_spec()
    >>> spec.n_states, spec.n_inputs, spec.gamma_bound
    (2, 1, 20.0)
    """
    return PlantSpec(
        f=("x1 + x2", "x1**2 + x1*x2 + log(1 + x2**2) + cos(x1*x2)"),
        B=((0.0,), (1.0,)),
        gamma=("20*sin(100*t)",),
        gamma_bound=20.0,
        name="paper_nonlinear",
    )


class Plant:
    """Compiled, vectorised true dynamics of one class of subsystems.

    Parameters
    ----------
    spec : PlantSpec
        The plain-data description.

    Examples
    --------
    >>> plant = Plant(paper_plant_spec())
    >>> plant.f(np.zeros((3, 2)))[:, 1]  # cos(0) = 1: the origin is not an open-loop equilibrium
    array([1., 1., 1.])
    """

    def __init__(self, spec: PlantSpec) -> None:
        self.spec = spec
        n = spec.n_states
        self.state_names = tuple(f"x{k + 1}" for k in range(n))
        self._f: list[Expression] = compile_expressions(
            spec.f, self.state_names, key=f"{spec.key}.f"
        )
        self._gamma: list[Expression] = compile_expressions(
            spec.gamma, (*self.state_names, "t"), key=f"{spec.key}.gamma"
        )
        self.B = np.asarray(spec.B, dtype=float)

    @property
    def n_states(self) -> int:
        """Number of states ``n_i``."""
        return self.spec.n_states

    @property
    def n_inputs(self) -> int:
        """Number of inputs ``m_i``."""
        return self.spec.n_inputs

    def f(self, X: np.ndarray) -> np.ndarray:
        """Drift ``f_i(x)`` for a batch ``X`` of shape ``(..., n)``; returns ``(..., n)``.

        Evaluated in ``np.longdouble`` when ``X`` is (``data.precision=extended``), else float64.
        """
        X = _as_real(X)
        cols = [X[..., k] for k in range(self.n_states)]
        return np.stack([e(*cols) for e in self._f], axis=-1)

    def gamma(self, X: np.ndarray, t: float | np.ndarray) -> np.ndarray:
        """Matched perturbation ``gamma_i(x, t)`` for a batch; returns ``(..., m)``."""
        X = _as_real(X)
        cols = [X[..., k] for k in range(self.n_states)]
        t = np.broadcast_to(np.asarray(t, dtype=float), X.shape[:-1])
        return np.stack([e(*cols, t) for e in self._gamma], axis=-1)

    def nominal_rhs(self, X: np.ndarray, U: np.ndarray, DW: np.ndarray) -> np.ndarray:
        """Nominal right-hand side ``f(x) + B u + D w`` for batches (``DW`` is ``D_i w_i``)."""
        return self.f(X) + U @ self.B.T + DW
