"""The dictionary ``Z_i(x) = [x; M(x)]`` of the paper (eq. ``eq: dictionary``).

A :class:`Dictionary` is a feature library in the spirit of pysindy: the linear block
``x1, ..., xn`` always comes first, followed by nonlinear terms ``M(x)`` given as safe
expression strings over ``x1..xn`` (see :mod:`ddism_lab.expressions`).  Nothing assumes
``Z(0) = 0``: e.g. the paper's ``cos(x1*x2)`` is 1 at the origin, and constant terms are
allowed.

Examples
--------
>>> import numpy as np
>>> d = Dictionary.paper_true()
>>> d.feature_names
('x1', 'x2', 'x1**2', 'x1*x2', 'log(1 + x2**2)', 'cos(x1*x2)')
>>> d.transform(np.zeros(2))
array([0., 0., 0., 0., 0., 1.])
>>> d.transform(np.ones((5, 7, 2))).shape
(5, 7, 6)
"""

from __future__ import annotations

import itertools
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ddism_lab.expressions import Expression, ExpressionError, compile_expression

__all__ = ["Dictionary", "DictionaryError"]

_PAPER_EXTENDED = (
    "x1**2",
    "x1*x2",
    "x2**2",
    "sin(x1*x2)",
    "cos(x1*x2)",
    "log(1 + x1**2)",
    "log(1 + x2**2)",
)
_PAPER_TRUE = ("x1**2", "x1*x2", "log(1 + x2**2)", "cos(x1*x2)")
_KINDS = ("paper_extended", "paper_true", "polynomial", "custom")
_CONFIG_KEYS = {
    "paper_extended": {"n_states"},
    "paper_true": {"n_states"},
    "polynomial": {"n_states", "degree", "include_interactions"},
    "custom": {"n_states", "terms", "names"},
}


_CONFIG_REQUIRED = {
    "paper_extended": (),
    "paper_true": (),
    "polynomial": ("n_states", "degree"),
    "custom": ("n_states", "terms"),
}


from ddism_lab.errors import DictionaryError  # noqa: E402 - defined in ddism_lab.errors


def _positive_int(value: object, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise DictionaryError(f"{what} must be a positive integer, got {value!r}")
    return int(value)


def _string_list(value: object, what: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise DictionaryError(f"{what} must be a list of expression strings, got {value!r}")
    return tuple(value)


class Dictionary:
    """Feature map ``Z(x) = [x1, ..., xn, m_1(x), ..., m_k(x)]`` (linear block first).

    Parameters
    ----------
    n_states : int
        State dimension ``n``; the variables are ``x1, ..., x{n}``.
    nonlinear_terms : sequence of str
        Expressions for ``M(x)``.  Terms that are (syntactically) affine in the states, such
        as ``"x1"`` or ``"2*x1 + 1"``, are refused because the linear block is always
        present; constant terms such as ``"1"`` are allowed.  Duplicates (also up to
        whitespace, e.g. ``"x1*x2"`` and ``"x1 * x2"``) are refused.
    key : str, optional
        Config key named in error messages; term ``i`` is reported as ``key[i]``.
    names : sequence of str, optional
        Display labels for the nonlinear terms (default: the term strings).  The linear
        block is always labelled ``x1..xn``.

    Raises
    ------
    DictionaryError
        For invalid parameters (an :class:`ExpressionError` for a bad term is re-raised as
        a :class:`DictionaryError` with the same message).

    Examples
    --------
    >>> d = Dictionary(2, ["x1**2", "1"])
    >>> d.n_features, d.n_nonlinear
    (4, 2)
    >>> Dictionary(2, ["2*x1"])
    Traceback (most recent call last):
    ...
    ddism_lab.dictionary.DictionaryError: dictionary.terms[0]: '2*x1' is affine in the states; \
the linear block x1..x2 is always included, so list only nonlinear (or constant) terms
    """

    __slots__ = ("_n", "_terms", "_names", "_exprs", "_key")

    def __init__(
        self,
        n_states: int,
        nonlinear_terms: Sequence[str],
        *,
        key: str = "dictionary.terms",
        names: Sequence[str] | None = None,
    ) -> None:
        n = _positive_int(n_states, "n_states")
        terms = _string_list(nonlinear_terms, key)
        variables = tuple(f"x{i + 1}" for i in range(n))
        exprs: list[Expression] = []
        seen: dict[str, int] = {}
        for i, term in enumerate(terms):
            try:
                expr = compile_expression(term, variables, key=f"{key}[{i}]")
            except ExpressionError as exc:
                raise DictionaryError(str(exc)) from None
            if expr.is_affine():
                raise DictionaryError(
                    f"{key}[{i}]: {term!r} is affine in the states; the linear block "
                    f"x1..x{n} is always included, so list only nonlinear (or constant) terms"
                )
            canonical = expr.to_source()
            if canonical in seen:
                raise DictionaryError(
                    f"{key}[{i}]: {term!r} duplicates {key}[{seen[canonical]}] "
                    f"({terms[seen[canonical]]!r}); remove one of them"
                )
            seen[canonical] = i
            exprs.append(expr)
        if names is not None:
            ok = not isinstance(names, str) and isinstance(names, Sequence)
            names = tuple(names) if ok else ()
            if not ok or len(names) != len(terms) or not all(isinstance(s, str) for s in names):
                raise DictionaryError(
                    f"{key}: names must be {len(terms)} strings (one per nonlinear term), "
                    f"got {names!r}"
                )
        self._n = n
        self._terms = tuple(t.strip() for t in terms)
        self._names = None if names is None else tuple(names)
        self._exprs = tuple(exprs)
        self._key = key

    # ------------------------------------------------------------------ properties
    @property
    def n_states(self) -> int:
        """State dimension ``n``."""
        return self._n

    @property
    def n_nonlinear(self) -> int:
        """Number of nonlinear terms ``z - n``."""
        return len(self._terms)

    @property
    def n_features(self) -> int:
        """Dictionary size ``z = n + n_nonlinear``."""
        return self._n + len(self._terms)

    @property
    def nonlinear_terms(self) -> tuple[str, ...]:
        """The nonlinear term strings (whitespace-stripped)."""
        return self._terms

    @property
    def expressions(self) -> tuple[Expression, ...]:
        """Compiled nonlinear terms (e.g. for :meth:`Expression.to_source`)."""
        return self._exprs

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Labels of all ``z`` features, linear block first."""
        linear = tuple(f"x{i + 1}" for i in range(self._n))
        return linear + (self._terms if self._names is None else self._names)

    # ------------------------------------------------------------------ evaluation
    def _check(self, X: Any) -> np.ndarray:
        if np.iscomplexobj(X):
            raise DictionaryError("Dictionary.transform: X must be real, got complex values")
        X = np.asarray(X)
        if X.dtype != np.longdouble:  # longdouble stays (the extended-precision design path)
            X = np.asarray(X, dtype=np.float64)
        if X.ndim == 0 or X.shape[-1] != self._n:
            raise DictionaryError(
                f"Dictionary.transform: X has shape {X.shape}, expected shape "
                f"(..., {self._n}) (last axis = n_states = {self._n})"
            )
        return X

    def transform_nonlinear(self, X: np.ndarray) -> np.ndarray:
        """Evaluate ``M(x)`` only.

        Parameters
        ----------
        X : array_like, shape (..., n_states)
            States; leading axes are batch axes.

        Returns
        -------
        numpy.ndarray, shape (..., n_nonlinear)
        """
        X = self._check(X)
        out = np.empty(X.shape[:-1] + (self.n_nonlinear,), dtype=X.dtype)
        columns = [X[..., i] for i in range(self._n)]
        for j, expr in enumerate(self._exprs):
            out[..., j] = expr(*columns)
        return out

    def transform(self, X: np.ndarray) -> np.ndarray:
        """Evaluate ``Z(x) = [x; M(x)]``.

        Parameters
        ----------
        X : array_like, shape (..., n_states)
            States; leading axes are batch axes (e.g. ``(N, T, n)``).

        Returns
        -------
        numpy.ndarray, shape (..., n_features)
            Float64 features, linear block first.

        Raises
        ------
        DictionaryError
            If the last axis of ``X`` is not ``n_states`` (the message names both shapes).
        """
        X = self._check(X)
        return np.concatenate([X, self.transform_nonlinear(X)], axis=-1)

    def index(self, term: str) -> int:
        """Position of a feature (``"x1"`` or a nonlinear term, up to whitespace) in ``Z``.

        Examples
        --------
        >>> Dictionary.paper_extended().index("cos(x1 * x2)")
        6
        """
        linear = [f"x{i + 1}" for i in range(self._n)]
        if isinstance(term, str) and term.strip() in linear:
            return linear.index(term.strip())
        try:
            target = compile_expression(term, linear).to_source()
        except ExpressionError as exc:
            raise DictionaryError(str(exc)) from None
        for j, expr in enumerate(self._exprs):
            if expr.to_source() == target:
                return self._n + j
        raise DictionaryError(f"{term!r} is not in {self!r}")

    # ------------------------------------------------------------------ composition
    def __add__(self, other: object) -> Dictionary:
        """Concatenate nonlinear terms (duplicates, up to whitespace, removed; order kept)."""
        if not isinstance(other, Dictionary):
            return NotImplemented
        if other.n_states != self.n_states:
            raise DictionaryError(
                f"cannot add dictionaries with n_states {self.n_states} and {other.n_states}"
            )
        terms, labels, seen = [], [], set()
        for d in (self, other):
            for term, label, expr in zip(d._terms, d.feature_names[d._n :], d._exprs, strict=True):
                if expr.to_source() not in seen:
                    seen.add(expr.to_source())
                    terms.append(term)
                    labels.append(label)
        custom = self._names is not None or other._names is not None
        return Dictionary(self._n, terms, key=self._key, names=labels if custom else None)

    # ------------------------------------------------------------------ specs & config
    def to_spec(self) -> dict[str, Any]:
        """Plain JSON data ``{"n_states": n, "terms": [...]}`` (plus ``"names"`` if set)."""
        spec: dict[str, Any] = {"n_states": self._n, "terms": list(self._terms)}
        if self._names is not None:
            spec["names"] = list(self._names)
        return spec

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any], *, key: str = "dictionary") -> Dictionary:
        """Inverse of :meth:`to_spec`.

        Examples
        --------
        >>> d = Dictionary.polynomial(2, 3)
        >>> Dictionary.from_spec(d.to_spec()) == d
        True
        """
        if not isinstance(spec, Mapping):
            raise DictionaryError(f"{key}: expected a mapping, got {spec!r}")
        unknown = sorted(set(spec) - {"n_states", "terms", "names"})
        if unknown:
            raise DictionaryError(f"{key}: unknown keys {unknown}; allowed: n_states, terms, names")
        for required in ("n_states", "terms"):
            if required not in spec:
                raise DictionaryError(f"{key}.{required} is required")
        return cls(spec["n_states"], spec["terms"], key=f"{key}.terms", names=spec.get("names"))

    @classmethod
    def paper_extended(cls) -> Dictionary:
        """The paper's 9-term extended dictionary (``n = 2``).

        ``[x1, x2, x1**2, x1*x2, x2**2, sin(x1*x2), cos(x1*x2), log(1 + x1**2),
        log(1 + x2**2)]``.
        """
        return cls(2, _PAPER_EXTENDED)

    @classmethod
    def paper_true(cls) -> Dictionary:
        """The paper's true 6-term dictionary (``n = 2``).

        ``[x1, x2, x1**2, x1*x2, log(1 + x2**2), cos(x1*x2)]``.
        """
        return cls(2, _PAPER_TRUE)

    @classmethod
    def polynomial(
        cls, n_states: int, degree: int, *, include_interactions: bool = True
    ) -> Dictionary:
        """Monomials of total degree ``2..degree`` (``degree = 1``: linear block only).

        Ordered by degree, then lexicographically in the variable indices (as
        ``itertools.combinations_with_replacement``); without interactions only the pure
        powers ``x_i**d`` are kept.

        Examples
        --------
        >>> Dictionary.polynomial(2, 3).nonlinear_terms
        ('x1**2', 'x1*x2', 'x2**2', 'x1**3', 'x1**2*x2', 'x1*x2**2', 'x2**3')
        >>> Dictionary.polynomial(2, 3, include_interactions=False).nonlinear_terms
        ('x1**2', 'x2**2', 'x1**3', 'x2**3')
        """
        n = _positive_int(n_states, "n_states")
        degree = _positive_int(degree, "degree")
        if not isinstance(include_interactions, bool | np.bool_):
            raise DictionaryError(
                f"include_interactions must be true or false, got {include_interactions!r}"
            )
        terms = []
        for d in range(2, degree + 1):
            for combo in itertools.combinations_with_replacement(range(n), d):
                if not include_interactions and len(set(combo)) > 1:
                    continue
                powers = [(i, combo.count(i)) for i in sorted(set(combo))]
                terms.append("*".join(f"x{i + 1}" + (f"**{p}" if p > 1 else "") for i, p in powers))
        return cls(n, terms)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], *, key: str = "dictionary") -> Dictionary:
        """Build a dictionary from a config mapping (e.g. a Hydra/OmegaConf node).

        Keys: ``kind`` (``"paper_extended"``, ``"paper_true"``, ``"polynomial"`` or
        ``"custom"``), ``n_states`` (required for polynomial/custom; must be 2 for the paper
        kinds if given), ``degree`` and ``include_interactions`` (polynomial), ``terms`` and
        ``names`` (custom), and ``extra_terms`` (optional list appended to any kind).  Keys
        whose value is ``None`` count as absent.

        Examples
        --------
        >>> d = Dictionary.from_config({"kind": "polynomial", "n_states": 2, "degree": 2,
        ...                             "extra_terms": ["cos(x1*x2)"]})
        >>> d.nonlinear_terms
        ('x1**2', 'x1*x2', 'x2**2', 'cos(x1*x2)')
        >>> Dictionary.from_config({"kind": "poly"})
        Traceback (most recent call last):
        ...
        ddism_lab.dictionary.DictionaryError: dictionary.kind: unknown kind 'poly'; choose \
one of paper_extended, paper_true, polynomial, custom
        """
        if not isinstance(cfg, Mapping):
            raise DictionaryError(f"{key}: expected a mapping, got {cfg!r}")
        cfg = {k: v for k, v in cfg.items() if v is not None}
        kind = cfg.pop("kind", None)
        if kind not in _KINDS:
            problem = "is required" if kind is None else f"unknown kind {kind!r}"
            raise DictionaryError(f"{key}.kind: {problem}; choose one of {', '.join(_KINDS)}")
        extra = cfg.pop("extra_terms", None)
        allowed = _CONFIG_KEYS[kind]
        unknown = sorted(set(cfg) - allowed)
        if unknown:
            raise DictionaryError(
                f"{key}.{unknown[0]}: not a valid key for kind {kind!r}; allowed keys are "
                f"kind, extra_terms, {', '.join(sorted(allowed))}"
            )
        for required in _CONFIG_REQUIRED[kind]:
            if required not in cfg:
                raise DictionaryError(f"{key}.{required} is required for kind {kind!r}")
        n = _positive_int(cfg["n_states"], f"{key}.n_states") if "n_states" in cfg else 2
        if kind in ("paper_extended", "paper_true"):
            if n != 2:
                raise DictionaryError(f"{key}.n_states: the paper dictionaries have 2 states")
            base = cls.paper_extended() if kind == "paper_extended" else cls.paper_true()
        elif kind == "polynomial":
            degree = _positive_int(cfg["degree"], f"{key}.degree")
            interactions = cfg.get("include_interactions", True)
            base = cls.polynomial(n, degree, include_interactions=interactions)
        else:
            base = cls(n, cfg["terms"], key=f"{key}.terms", names=cfg.get("names"))
        if extra is None:
            return base
        extra_dict = cls(n, _string_list(extra, f"{key}.extra_terms"), key=f"{key}.extra_terms")
        return base + extra_dict

    # ------------------------------------------------------------------ dunder
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Dictionary):
            return NotImplemented
        return self.to_spec() == other.to_spec()

    def __hash__(self) -> int:
        return hash((self._n, self._terms, self._names))

    def __repr__(self) -> str:
        names = "" if self._names is None else f", names={list(self._names)!r}"
        return f"Dictionary(n_states={self._n}, nonlinear_terms={list(self._terms)!r}{names})"

    def __getstate__(self) -> dict[str, Any]:
        return {"spec": self.to_spec(), "key": self._key}

    def __setstate__(self, state: dict[str, Any]) -> None:
        spec = state["spec"]
        Dictionary.__init__(
            self, spec["n_states"], spec["terms"], key=state["key"], names=spec.get("names")
        )
