"""Interconnection topologies of the network (paper eqs. ``internal-connection`` and Section V).

Subsystem ``i`` (the *receiver*) gets the internal input ``w_ij = x_j`` from each of its
*senders* ``j``; the coupling block is ``D_ij = weight_ij * pattern`` with an ``n x n``
``pattern`` kept outside this module. Indices are 0-based: the paper's subsystem 1 is index 0.

Nothing here grows as ``N**2``. Sparse topologies store, for each receiver, its senders in
CSR form (``indptr``, ``indices``, ``weights``). The fully connected network is a structured
operator (``kind="all_to_all"``) described by ``N`` and a single weight; its ``N (N - 1)``
edges are generated only when explicitly asked for a small ``N`` (or as a bounded sample).

The small-gain test of Section IV (eqs. ``new11`` and ``comp con``) only needs two network
reductions, both provided here in ``O(N + E)``:

* ``||D_i||^2 = in_weight_sq_sum()[i] * ||pattern||^2`` (exact, because all blocks of the
  row ``D_i = [D_i1 ... D_iN]`` share one pattern), hence ``rho_i = ||D_i||^2 / mu_i``;
* ``Xi_j = -kappa_j + out_sum(rho)[j] / alpha1_j``, the column sums of
  ``-H + rho_hat`` with ``rho_hat_ij = rho_i / alpha1_j`` for every edge ``j -> i``.

Examples
--------
>>> net = ring(4, 0.01)
>>> net.senders(0)[0], net.senders(2)[0]
(array([3]), array([1]))
>>> rho = net.in_weight_sq_sum() * 1.0 / 1.0          # ||pattern|| = 1, mu = 1
>>> xi = -1.0 + net.out_sum(rho) / 0.1674             # kappa = 1, alpha1 = 0.1674
>>> print(np.round(xi, 4))
[-0.9994 -0.9994 -0.9994 -0.9994]
"""

from __future__ import annotations

import csv
import math
import numbers
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp

__all__ = [
    "TopologyError",
    "Interconnection",
    "fully_connected",
    "ring",
    "line",
    "star",
    "binary_tree",
    "grid",
    "erdos_renyi",
    "small_world",
    "from_edge_list",
    "build_topology",
    "TOPOLOGIES",
    "MAX_DENSE_ALL_TO_ALL",
]

#: Largest ``N`` for which an all-to-all network may be materialised edge by edge.
MAX_DENSE_ALL_TO_ALL = 5000

_KINDS = ("sparse", "all_to_all")
_CACHE_KEYS = ("_csr", "_row_ids")
_SMALL_WORLD_ROUNDS = 16


class TopologyError(ValueError):
    """Invalid interconnection data or topology parameters."""


# ----------------------------------------------------------------------------------------------
# Parameter validation helpers (messages name the config key, e.g. ``topology.n_subsystems``)
# ----------------------------------------------------------------------------------------------


def _is_int(value: object) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _check_int(value: object, key: str, minimum: int = 0) -> int:
    if not _is_int(value) or int(value) < minimum:  # type: ignore[call-overload]
        raise TopologyError(f"{key} must be an integer >= {minimum}, got {value!r}")
    return int(value)  # type: ignore[call-overload]


def _check_float(value: object, key: str) -> float:
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        raise TopologyError(f"{key} must be a finite real number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise TopologyError(f"{key} must be a finite real number, got {value!r}")
    return out


def _check_prob(value: object, key: str) -> float:
    out = _check_float(value, key)
    if not 0.0 <= out <= 1.0:
        raise TopologyError(f"{key} must lie in [0, 1], got {value!r}")
    return out


def _check_bool(value: object, key: str) -> bool:
    if not isinstance(value, bool | np.bool_):
        raise TopologyError(f"{key} must be a boolean, got {value!r}")
    return bool(value)


def _frozen(array: np.ndarray) -> np.ndarray:
    """Read-only view (the caller's array keeps its own flags)."""
    view = array.view()
    view.flags.writeable = False
    return view


def _jsonable(value: Any) -> Any:
    """Convert numpy scalars, paths, tuples and nested dicts to JSON-able objects."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


# ----------------------------------------------------------------------------------------------
# The interconnection object
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False, repr=False)
class Interconnection:
    """Who feeds whom, with which weight: ``Y_i = sum_j w_ij X_j`` over the senders ``j`` of ``i``.

    Parameters
    ----------
    name : str
        Topology name (``"ring"``, ``"star"``, ...).
    n_subsystems : int
        Number of subsystems ``N >= 1``.
    kind : {"sparse", "all_to_all"}
        ``"sparse"``: CSR arrays below. ``"all_to_all"``: every ``i`` receives from every
        ``j != i`` with the uniform ``weight``; nothing of size ``N**2`` is stored.
    indptr : numpy.ndarray or None
        ``(N + 1,)`` int64 row pointers; row ``i`` holds the senders of receiver ``i``.
        Sparse only.
    indices : numpy.ndarray or None
        ``(nnz,)`` int64 sender indices, strictly increasing within a row (so no duplicates),
        no self loops. Sparse only.
    weights : numpy.ndarray or None
        ``(nnz,)`` finite float64 coupling weights ``w_ij``. Sparse only.
    weight : float or None
        Uniform finite weight. All-to-all only.
    params : dict
        Builder parameters (provenance); stored as a shallow copy.

    Raises
    ------
    TopologyError
        If any array has the wrong shape, dtype or content.

    Notes
    -----
    The arrays are stored as read-only views. Instances compare equal when they describe the
    same network (same name, kind, ``N``, weights and edges); they are not hashable. Derived
    data (the scipy matrix used by :meth:`apply`, receiver ids) are cached lazily and dropped
    on pickling.

    Examples
    --------
    >>> net = Interconnection("pair", 2, "sparse", np.array([0, 1, 2]), np.array([1, 0]),
    ...                       np.array([0.5, 0.25]))
    >>> net.in_degree(), net.n_edges
    (array([1, 1]), 2)
    >>> Interconnection("bad", 2, "sparse", np.array([0, 1, 1]), np.array([0]), np.array([1.0]))
    Traceback (most recent call last):
        ...
    ddism_lab.topology.TopologyError: Interconnection 'bad': self loop at receiver 0 (indices \
must not contain the receiver itself)
    """

    name: str
    n_subsystems: int
    kind: Literal["sparse", "all_to_all"]
    indptr: np.ndarray | None = None
    indices: np.ndarray | None = None
    weights: np.ndarray | None = None
    weight: float | None = None
    params: dict = field(default_factory=dict)

    # -- validation ----------------------------------------------------------------------------

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if not isinstance(self.name, str) or not self.name:
            raise TopologyError(
                f"Interconnection name must be a non-empty string, got {self.name!r}"
            )
        where = f"Interconnection {self.name!r}"
        if not _is_int(self.n_subsystems) or int(self.n_subsystems) < 1:
            raise TopologyError(
                f"{where}: n_subsystems must be an integer >= 1, got {self.n_subsystems!r}"
            )
        n = int(self.n_subsystems)
        set_(self, "n_subsystems", n)
        if self.kind not in _KINDS:
            raise TopologyError(f"{where}: kind must be one of {_KINDS}, got {self.kind!r}")
        if not isinstance(self.params, Mapping):
            raise TopologyError(f"{where}: params must be a dict, got {type(self.params).__name__}")
        set_(self, "params", dict(self.params))

        if self.kind == "all_to_all":
            if self.indptr is not None or self.indices is not None or self.weights is not None:
                raise TopologyError(
                    f"{where}: an all_to_all network stores no indptr/indices/"
                    "weights (set them to None and use `weight`)"
                )
            if self.weight is None:
                raise TopologyError(f"{where}: an all_to_all network needs a uniform `weight`")
            set_(self, "weight", _check_float(self.weight, f"{where}: weight"))
            return

        if self.weight is not None:
            raise TopologyError(
                f"{where}: a sparse network stores per-edge `weights`; `weight` must be None"
            )
        if self.indptr is None or self.indices is None or self.weights is None:
            raise TopologyError(f"{where}: a sparse network needs indptr, indices and weights")
        indptr = self._int_array(self.indptr, "indptr", where)
        indices = self._int_array(self.indices, "indices", where)
        weights = np.asarray(self.weights)
        if weights.dtype.kind not in "biuf":
            raise TopologyError(f"{where}: weights must be real numbers, got dtype {weights.dtype}")
        weights = weights.astype(np.float64, copy=False)

        if indptr.shape != (n + 1,):
            raise TopologyError(
                f"{where}: indptr must have shape ({n + 1},) = (N + 1,), got {indptr.shape}"
            )
        if indices.ndim != 1 or weights.ndim != 1 or indices.shape != weights.shape:
            raise TopologyError(
                f"{where}: indices and weights must be 1-D of equal length, "
                f"got shapes {indices.shape} and {weights.shape}"
            )
        nnz = indices.shape[0]
        if indptr[0] != 0 or indptr[-1] != nnz:
            raise TopologyError(
                f"{where}: indptr must start at 0 and end at nnz = {nnz}, "
                f"got {int(indptr[0])} ... {int(indptr[-1])}"
            )
        if np.any(np.diff(indptr) < 0):
            raise TopologyError(f"{where}: indptr must be non-decreasing")
        if nnz:
            bad = (indices < 0) | (indices >= n)
            if bad.any():
                k = int(np.argmax(bad))
                raise TopologyError(
                    f"{where}: sender index {int(indices[k])} out of range "
                    f"[0, {n}) (0-based indices)"
                )
            if not np.all(np.isfinite(weights)):
                k = int(np.argmax(~np.isfinite(weights)))
                raise TopologyError(
                    f"{where}: weights must be finite, got {weights[k]!r} at position {k}"
                )
            rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
            loops = indices == rows
            if loops.any():
                r = int(rows[np.argmax(loops)])
                raise TopologyError(
                    f"{where}: self loop at receiver {r} (indices must not "
                    "contain the receiver itself)"
                )
            same_row = rows[1:] == rows[:-1]
            unsorted = same_row & (indices[1:] <= indices[:-1])
            if unsorted.any():
                k = int(np.argmax(unsorted))
                what = "duplicate sender" if indices[k + 1] == indices[k] else "unsorted senders"
                raise TopologyError(
                    f"{where}: {what} in row {int(rows[k])} (senders must be "
                    "strictly increasing within a row)"
                )
        set_(self, "indptr", _frozen(indptr))
        set_(self, "indices", _frozen(indices))
        set_(self, "weights", _frozen(weights))

    @staticmethod
    def _int_array(value: Any, label: str, where: str) -> np.ndarray:
        arr = np.asarray(value)
        if arr.dtype.kind not in "iu":
            if arr.size == 0 and arr.dtype.kind == "f":
                arr = arr.astype(np.int64)
            else:
                raise TopologyError(
                    f"{where}: {label} must be an integer array, got dtype {arr.dtype}"
                )
        if arr.ndim != 1:
            raise TopologyError(f"{where}: {label} must be 1-D, got shape {arr.shape}")
        return arr.astype(np.int64, copy=False)

    # -- dunder --------------------------------------------------------------------------------

    def __repr__(self) -> str:
        return (
            f"Interconnection(name={self.name!r}, n_subsystems={self.n_subsystems}, "
            f"kind={self.kind!r}, n_edges={self.n_edges})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Interconnection):
            return NotImplemented
        if (self.name, self.kind, self.n_subsystems, self.weight) != (
            other.name,
            other.kind,
            other.n_subsystems,
            other.weight,
        ):
            return False
        if self.kind == "all_to_all":
            return True
        return (
            np.array_equal(self.indptr, other.indptr)
            and np.array_equal(self.indices, other.indices)
            and np.array_equal(self.weights, other.weights)
        )

    __hash__ = None  # type: ignore[assignment]

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in _CACHE_KEYS}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        for key in ("indptr", "indices", "weights"):
            if state.get(key) is not None:
                self.__dict__[key] = _frozen(np.asarray(state[key]))

    # -- cached helpers ------------------------------------------------------------------------

    @cached_property
    def _row_ids(self) -> np.ndarray:
        """Receiver of every stored edge, ``(nnz,)`` int64 (sparse only)."""
        assert self.indptr is not None
        return _frozen(
            np.repeat(np.arange(self.n_subsystems, dtype=np.int64), np.diff(self.indptr))
        )

    @cached_property
    def _csr(self) -> sp.csr_matrix:
        """Weighted ``N x N`` receiver-by-sender matrix (sparse only)."""
        assert self.indptr is not None and self.indices is not None and self.weights is not None
        n = self.n_subsystems
        mat = sp.csr_matrix(
            (self.weights.copy(), self.indices.copy(), self.indptr.copy()), shape=(n, n)
        )
        mat.has_sorted_indices = True
        return mat

    def _check_receiver(self, i: object) -> int:
        if not _is_int(i) or not 0 <= int(i) < self.n_subsystems:  # type: ignore[call-overload]
            raise TopologyError(
                f"subsystem index must be an integer in [0, {self.n_subsystems}), got {i!r}"
            )
        return int(i)  # type: ignore[call-overload]

    def _check_stack(self, X: Any, label: str) -> np.ndarray:
        arr = np.asarray(X)
        if arr.ndim < 1 or arr.shape[0] != self.n_subsystems:
            raise TopologyError(
                f"{label} must have shape (N, ...) with N = {self.n_subsystems}, got {arr.shape}"
            )
        if arr.dtype.kind not in "biufc":
            raise TopologyError(f"{label} must be numeric, got dtype {arr.dtype}")
        return arr.astype(np.result_type(arr.dtype, np.float64), copy=False)

    # -- queries -------------------------------------------------------------------------------

    def senders(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Senders of receiver ``i`` and their weights.

        Parameters
        ----------
        i : int
            Receiver index in ``[0, N)``.

        Returns
        -------
        indices : numpy.ndarray
            Sorted int64 sender indices ``j`` (``x_j`` enters subsystem ``i``).
        weights : numpy.ndarray
            Matching float64 weights ``w_ij``.

        Examples
        --------
        >>> fully_connected(4, 0.5).senders(2)
        (array([0, 1, 3]), array([0.5, 0.5, 0.5]))
        """
        i = self._check_receiver(i)
        if self.kind == "all_to_all":
            n = self.n_subsystems
            idx = np.concatenate(
                [np.arange(i, dtype=np.int64), np.arange(i + 1, n, dtype=np.int64)]
            )
            return idx, np.full(n - 1, self.weight, dtype=np.float64)
        assert self.indptr is not None and self.indices is not None and self.weights is not None
        lo, hi = int(self.indptr[i]), int(self.indptr[i + 1])
        return self.indices[lo:hi], self.weights[lo:hi]

    def in_degree(self) -> np.ndarray:
        """Number of senders of each receiver, ``(N,)`` int64.

        Examples
        --------
        >>> star(4, 1.0).in_degree()
        array([0, 1, 1, 1])
        """
        if self.kind == "all_to_all":
            return np.full(self.n_subsystems, self.n_subsystems - 1, dtype=np.int64)
        assert self.indptr is not None
        return np.diff(self.indptr)

    def out_degree(self) -> np.ndarray:
        """Number of receivers fed by each sender ``j``, ``(N,)`` int64.

        Examples
        --------
        >>> star(4, 1.0).out_degree()
        array([3, 0, 0, 0])
        """
        if self.kind == "all_to_all":
            return np.full(self.n_subsystems, self.n_subsystems - 1, dtype=np.int64)
        assert self.indices is not None
        return np.bincount(self.indices, minlength=self.n_subsystems).astype(np.int64)

    def in_weight_sq_sum(self) -> np.ndarray:
        """``sum_j w_ij**2`` per receiver, ``(N,)`` float64.

        Since every block is ``D_ij = w_ij * pattern``,
        ``||D_i||^2 = in_weight_sq_sum()[i] * ||pattern||^2`` exactly (induced 2-norm of the
        row ``D_i = [D_i1 ... D_iN]``).

        Examples
        --------
        >>> print(f"{fully_connected(1000, 5e-4).in_weight_sq_sum()[0]:.4e}")  # paper rho_i
        2.4975e-04
        """
        n = self.n_subsystems
        if self.kind == "all_to_all":
            assert self.weight is not None
            return np.full(n, (n - 1) * self.weight**2, dtype=np.float64)
        assert self.weights is not None
        return np.bincount(self._row_ids, weights=self.weights**2, minlength=n)

    def out_sum(self, values: Any, *, weighted: bool = False) -> np.ndarray:
        """Sum of ``values`` over the receivers of each sender.

        ``s_j = sum_{i : j -> i} values[i]`` (or ``sum_i w_ij values[i]`` when ``weighted``),
        i.e. the transpose of the pattern applied to ``values``. With ``values = rho`` this
        gives the column sums of ``rho_hat`` in eq. ``comp con``:
        ``Xi_j = -kappa_j + out_sum(rho)[j] / alpha1_j``.

        Parameters
        ----------
        values : array_like
            ``(N, ...)`` per-receiver values.
        weighted : bool, default False
            Multiply each term by the edge weight ``w_ij``.

        Returns
        -------
        numpy.ndarray
            ``(N, ...)`` per-sender sums. For all-to-all, ``sum(values) - values[j]``
            (times the weight when ``weighted``).

        Examples
        --------
        >>> line(4, 1.0).out_sum(np.array([1.0, 2.0, 3.0, 4.0]))
        array([2., 3., 4., 0.])
        """
        vals = self._check_stack(values, "values")
        if self.kind == "all_to_all":
            out = vals.sum(axis=0) - vals
            return out * self.weight if weighted else out
        assert self.indices is not None and self.weights is not None
        n = self.n_subsystems
        flat = vals.reshape(n, -1)
        coef = self.weights if weighted else None
        cols = []
        for c in range(flat.shape[1]):
            contrib = flat[self._row_ids, c]
            if coef is not None:
                contrib = contrib * coef
            if np.iscomplexobj(contrib):
                part = np.bincount(
                    self.indices, weights=contrib.real, minlength=n
                ) + 1j * np.bincount(self.indices, weights=contrib.imag, minlength=n)
            else:
                part = np.bincount(self.indices, weights=contrib, minlength=n)
            cols.append(part)
        out = np.stack(cols, axis=1) if cols else np.zeros((n, 0), dtype=flat.dtype)
        return out.astype(flat.dtype, copy=False).reshape(vals.shape)

    def apply(self, X: Any) -> np.ndarray:
        """Internal-input aggregation ``Y_i = sum_j w_ij X_j`` for every receiver.

        Parameters
        ----------
        X : array_like
            ``(N, ...)`` stacked per-subsystem quantities (e.g. states ``(N, n)``).

        Returns
        -------
        numpy.ndarray
            ``(N, ...)``. The coupling term of subsystem ``i`` is ``Y[i] @ pattern.T``.
            Cost ``O(E)`` (sparse) or ``O(N)`` (all-to-all, as ``weight * (X.sum(0) - X)``).

        Examples
        --------
        >>> ring(3, 2.0).apply(np.array([1.0, 10.0, 100.0]))
        array([200.,   2.,  20.])
        >>> fully_connected(3, 1.0).apply(np.array([[1.0], [10.0], [100.0]]))[:, 0]
        array([110., 101.,  11.])
        """
        arr = self._check_stack(X, "X")
        if self.kind == "all_to_all":
            return self.weight * (arr.sum(axis=0) - arr)
        flat = arr.reshape(self.n_subsystems, -1)
        return np.asarray(self._csr @ flat).reshape(arr.shape)

    def apply_rows(self, rows: Any, X: Any) -> np.ndarray:
        """Like :meth:`apply` but only for the receivers ``rows``.

        Parameters
        ----------
        rows : int or array_like of int
            Receiver indices in ``[0, N)`` (any order, repeats allowed).
        X : array_like
            ``(N, ...)`` quantities of **all** subsystems.

        Returns
        -------
        numpy.ndarray
            ``(len(rows), ...)``, or ``X.shape[1:]`` when ``rows`` is a scalar.

        Examples
        --------
        >>> ring(3, 2.0).apply_rows([2, 0], np.array([1.0, 10.0, 100.0]))
        array([ 20., 200.])
        """
        arr = self._check_stack(X, "X")
        idx = np.asarray(rows)
        scalar = idx.ndim == 0
        idx = np.atleast_1d(idx)
        if idx.ndim != 1 or (idx.size and idx.dtype.kind not in "iu"):
            raise TopologyError(f"rows must be an integer or a 1-D integer array, got {rows!r}")
        idx = idx.astype(np.int64, copy=False)
        if idx.size and (idx.min() < 0 or idx.max() >= self.n_subsystems):
            raise TopologyError(
                f"rows must lie in [0, {self.n_subsystems}), got min "
                f"{int(idx.min())}, max {int(idx.max())}"
            )
        if self.kind == "all_to_all":
            out = self.weight * (arr.sum(axis=0) - arr[idx])
        else:
            flat = arr.reshape(self.n_subsystems, -1)
            out = np.asarray(self._csr[idx] @ flat).reshape((idx.size,) + arr.shape[1:])
        return out[0] if scalar else out

    def is_symmetric(self) -> bool:
        """Whether ``j -> i`` with weight ``w`` implies ``i -> j`` with the same weight.

        Examples
        --------
        >>> ring(3, 1.0).is_symmetric(), grid(2, 2, 1.0).is_symmetric()
        (False, True)
        """
        if self.kind == "all_to_all":
            return True
        diff = self._csr - self._csr.T
        return bool(diff.count_nonzero() == 0)

    @property
    def n_edges(self) -> int:
        """Number of directed edges ``j -> i`` (``N (N - 1)`` for all-to-all)."""
        if self.kind == "all_to_all":
            return self.n_subsystems * (self.n_subsystems - 1)
        assert self.indices is not None
        return int(self.indices.shape[0])

    def edges(
        self, max_edges: int | None = None, rng: np.random.Generator | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Edge list ``(receiver, sender, weight)``, optionally a uniform sample.

        Parameters
        ----------
        max_edges : int, optional
            Return a uniform sample without replacement of at most this many edges (e.g. to
            draw big graphs). ``None`` returns all edges; for all-to-all this is refused when
            ``N > MAX_DENSE_ALL_TO_ALL``.
        rng : numpy.random.Generator, optional
            Source of the sample; defaults to ``numpy.random.default_rng(0)`` so drawings are
            reproducible.

        Returns
        -------
        receiver, sender : numpy.ndarray
            int64 arrays, sorted by ``(receiver, sender)``.
        weight : numpy.ndarray
            float64 weights.

        Examples
        --------
        >>> r, s, w = fully_connected(3, 0.1).edges()
        >>> r, s
        (array([0, 0, 1, 1, 2, 2]), array([1, 2, 0, 2, 0, 1]))
        >>> len(fully_connected(10**6, 0.1).edges(max_edges=5)[0])
        5
        """
        total = self.n_edges
        if max_edges is not None:
            max_edges = _check_int(max_edges, "max_edges")
        if max_edges is None or max_edges >= total:
            if self.kind == "all_to_all" and self.n_subsystems > MAX_DENSE_ALL_TO_ALL:
                raise TopologyError(
                    f"refusing to materialise the {total} edges of an all-to-all network with "
                    f"N = {self.n_subsystems} > {MAX_DENSE_ALL_TO_ALL}; pass max_edges to get "
                    "a uniform sample"
                )
            ids = np.arange(total, dtype=np.int64)
        else:
            gen = np.random.default_rng(0) if rng is None else rng
            ids = np.sort(gen.choice(total, size=max_edges, replace=False).astype(np.int64))
        return self._edges_from_ids(ids)

    def _edges_from_ids(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.kind == "all_to_all":
            m = self.n_subsystems - 1
            if ids.size == 0:
                empty = np.zeros(0, dtype=np.int64)
                return empty, empty.copy(), np.zeros(0, dtype=np.float64)
            recv, r = np.divmod(ids, m)
            send = r + (r >= recv)
            return recv, send, np.full(ids.size, self.weight, dtype=np.float64)
        assert self.indptr is not None and self.indices is not None and self.weights is not None
        recv = np.searchsorted(self.indptr, ids, side="right").astype(np.int64) - 1
        return recv, np.array(self.indices[ids]), np.array(self.weights[ids])

    def to_scipy(self) -> sp.csr_matrix:
        """``N x N`` weighted matrix ``M[i, j] = w_ij`` (receiver by sender), a fresh copy.

        Raises
        ------
        TopologyError
            For all-to-all networks with ``N > MAX_DENSE_ALL_TO_ALL`` (use :meth:`apply`).

        Examples
        --------
        >>> line(3, 0.5).to_scipy().toarray()
        array([[0. , 0. , 0. ],
               [0.5, 0. , 0. ],
               [0. , 0.5, 0. ]])
        """
        n = self.n_subsystems
        if self.kind == "sparse":
            return self._csr.copy()
        if n > MAX_DENSE_ALL_TO_ALL:
            raise TopologyError(
                f"refusing to build a {n} x {n} matrix with {self.n_edges} nonzeros for an "
                f"all-to-all network (N > {MAX_DENSE_ALL_TO_ALL}); use apply()/out_sum(), "
                "which are O(N)"
            )
        recv, send, w = self.edges()
        indptr = np.arange(0, n * (n - 1) + 1, max(n - 1, 1), dtype=np.int64)[: n + 1]
        if n == 1:
            indptr = np.zeros(2, dtype=np.int64)
        mat = sp.csr_matrix((w, send, indptr), shape=(n, n))
        mat.has_sorted_indices = True
        return mat

    def subnetwork(self, members: Any) -> Interconnection:
        """The edges among ``members`` only, re-indexed ``0..S-1`` in the order of ``members``.

        ``members`` must be sorted and distinct. Used for one class of a network of several
        classes: its own edges, whose small-gain sums are part of the network's.

        Examples
        --------
        >>> sub = ring(6, 0.5).subnetwork([0, 1, 2])
        >>> sub.n_subsystems, sub.n_edges, sub.senders(1)[0].tolist()
        (3, 2, [0])
        """
        members = np.asarray(members, dtype=np.int64)
        S = int(members.size)
        if (
            S == 0
            or np.any(np.diff(members) <= 0)
            or members[0] < 0
            or members[-1] >= self.n_subsystems
        ):
            raise TopologyError(
                f"subnetwork: members must be sorted, distinct and within 0..{self.n_subsystems - 1}"
            )
        name = f"{self.name}[{S} of {self.n_subsystems}]"
        if self.kind == "all_to_all":
            return Interconnection(name, S, "all_to_all", weight=self.weight, params=self.params)
        local = np.full(self.n_subsystems, -1, dtype=np.int64)
        local[members] = np.arange(S)
        rows = self._row_ids
        keep = (local[rows] >= 0) & (local[self.indices] >= 0)
        recv = local[rows[keep]]
        indptr = np.zeros(S + 1, dtype=np.int64)
        np.cumsum(np.bincount(recv, minlength=S), out=indptr[1:])
        return Interconnection(
            name,
            S,
            "sparse",
            indptr,
            local[self.indices[keep]],
            self.weights[keep],
            None,
            self.params,
        )

    def nbytes(self, *, include_cache: bool = False) -> int:
        """Bytes held by the stored arrays (``O(N + E)``; ``O(1)`` for all-to-all).

        Parameters
        ----------
        include_cache : bool, default False
            Also count lazily built caches (scipy matrix, receiver ids) if present.

        Examples
        --------
        >>> fully_connected(10, 1.0).nbytes() == fully_connected(10**6, 1.0).nbytes()
        True
        """
        total = 0
        for arr in (self.indptr, self.indices, self.weights):
            if arr is not None:
                total += int(arr.nbytes)
        if include_cache:
            if "_row_ids" in self.__dict__:
                total += int(self.__dict__["_row_ids"].nbytes)
            if "_csr" in self.__dict__:
                mat = self.__dict__["_csr"]
                total += int(mat.data.nbytes + mat.indices.nbytes + mat.indptr.nbytes)
        return total

    def summary(self) -> dict:
        """JSON-able description (for logs and run manifests).

        Returns
        -------
        dict
            Keys ``name``, ``n_subsystems``, ``kind``, ``n_edges``, ``max_in_degree``,
            ``max_out_degree``, ``weight_min``, ``weight_max``, ``nbytes``, ``params``.

        Examples
        --------
        >>> s = star(5, 0.01).summary()
        >>> s["n_edges"], s["max_in_degree"], s["max_out_degree"], s["params"]
        (4, 1, 4, {'weight': 0.01})
        """
        if self.kind == "all_to_all" or self.n_edges == 0:
            wmin = wmax = self.weight if self.n_edges else None
        else:
            assert self.weights is not None
            wmin, wmax = float(self.weights.min()), float(self.weights.max())
        return {
            "name": self.name,
            "n_subsystems": self.n_subsystems,
            "kind": self.kind,
            "n_edges": self.n_edges,
            "max_in_degree": int(self.in_degree().max()),
            "max_out_degree": int(self.out_degree().max()),
            "weight_min": wmin,
            "weight_max": wmax,
            "nbytes": self.nbytes(),
            "params": _jsonable(self.params),
        }


# ----------------------------------------------------------------------------------------------
# Builders
# ----------------------------------------------------------------------------------------------


def _from_senders(
    name: str, n: int, senders: np.ndarray, counts: np.ndarray, weight: float, params: dict
) -> Interconnection:
    """Uniform-weight sparse network from row-ordered senders and per-receiver counts."""
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    senders = np.asarray(senders, dtype=np.int64)
    return Interconnection(
        name,
        n,
        "sparse",
        indptr,
        senders,
        np.full(senders.shape[0], weight, dtype=np.float64),
        None,
        params,
    )


def _from_pairs(
    name: str, n: int, recv: np.ndarray, send: np.ndarray, weights: np.ndarray, params: dict
) -> Interconnection:
    """Sparse network from unsorted, duplicate-free ``(receiver, sender)`` pairs."""
    order = np.lexsort((send, recv))
    recv, send, weights = recv[order], send[order], weights[order]
    counts = np.bincount(recv, minlength=n)
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=indptr[1:])
    return Interconnection(
        name,
        n,
        "sparse",
        indptr,
        send.astype(np.int64, copy=False),
        weights.astype(np.float64, copy=False),
        None,
        params,
    )


def _chain(
    name: str, n: int, parent: Callable[[np.ndarray], np.ndarray], weight: float, params: dict
) -> Interconnection:
    """Node 0 receives nothing; node ``c >= 1`` receives from ``parent(c)``."""
    counts = np.ones(n, dtype=np.int64)
    counts[0] = 0
    return _from_senders(name, n, parent(np.arange(1, n, dtype=np.int64)), counts, weight, params)


def fully_connected(n_subsystems: int, weight: float) -> Interconnection:
    """Every subsystem receives from all others (paper Section V-A, eq. ``ex1``).

    Parameters
    ----------
    n_subsystems : int
        ``N >= 1``.
    weight : float
        Uniform coupling weight (``5e-4`` in the paper).

    Returns
    -------
    Interconnection
        ``kind="all_to_all"``; ``O(1)`` storage.

    Examples
    --------
    >>> net = fully_connected(1000, 5e-4)
    >>> net.kind, net.n_edges, net.nbytes()
    ('all_to_all', 999000, 0)
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    w = _check_float(weight, "topology.weight")
    return Interconnection("fully_connected", n, "all_to_all", weight=w, params={"weight": w})


def ring(n_subsystems: int, weight: float) -> Interconnection:
    """Subsystem ``i`` receives from ``i - 1``; subsystem 0 from ``N - 1`` (eq. ``ex2``).

    For ``N = 1`` the only candidate is a self loop, so the network has no edges.

    Examples
    --------
    >>> ring(4, 0.01).indices
    array([3, 0, 1, 2])
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    w = _check_float(weight, "topology.weight")
    params = {"weight": w}
    if n == 1:
        return _from_senders("ring", 1, np.zeros(0, np.int64), np.zeros(1, np.int64), w, params)
    senders = (np.arange(n, dtype=np.int64) - 1) % n
    return _from_senders("ring", n, senders, np.ones(n, dtype=np.int64), w, params)


def line(n_subsystems: int, weight: float) -> Interconnection:
    """Subsystem ``i >= 1`` receives from ``i - 1``; subsystem 0 receives nothing.

    Examples
    --------
    >>> line(4, 0.01).in_degree()
    array([0, 1, 1, 1])
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    w = _check_float(weight, "topology.weight")
    return _chain("line", n, lambda c: c - 1, w, {"weight": w})


def star(n_subsystems: int, weight: float) -> Interconnection:
    """Every leaf ``1..N-1`` receives from the hub 0; the hub receives nothing (eq. ``ex4``).

    Examples
    --------
    >>> star(5, 0.01).senders(3)
    (array([0]), array([0.01]))
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    w = _check_float(weight, "topology.weight")
    return _chain("star", n, np.zeros_like, w, {"weight": w})


def binary_tree(n_subsystems: int, weight: float) -> Interconnection:
    """Child ``c`` receives from its parent ``(c - 1) // 2``; the root 0 receives nothing.

    This is the paper's ``i in {2j, 2j + 1}`` receives from ``j`` (1-based) in 0-based form.
    The paper uses ``N = 2**l - 1`` (complete tree) but any ``N >= 1`` is accepted.

    Examples
    --------
    >>> binary_tree(7, 1.0).indices
    array([0, 0, 1, 1, 2, 2])
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    w = _check_float(weight, "topology.weight")
    return _chain("binary_tree", n, lambda c: (c - 1) // 2, w, {"weight": w})


def grid(rows: int, cols: int, weight: float, *, periodic: bool = False) -> Interconnection:
    """2-D 4-neighbour grid (torus when ``periodic``); node ``r * cols + c``.

    Each node receives from its up to 4 neighbours. On a periodic grid with ``rows <= 2`` or
    ``cols <= 2`` wrapped neighbours coincide or equal the node itself; such duplicates and
    self loops are removed, so e.g. a ``2 x 3`` torus has in-degree 3.

    Parameters
    ----------
    rows, cols : int
        Grid size (``>= 1`` each).
    weight : float
        Uniform coupling weight.
    periodic : bool, default False
        Wrap around both directions.

    Returns
    -------
    Interconnection
        Symmetric sparse network named ``"grid"`` or ``"torus"``.

    Examples
    --------
    >>> grid(3, 3, 1.0).senders(4)[0]
    array([1, 3, 5, 7])
    >>> grid(3, 3, 1.0, periodic=True).senders(0)[0]
    array([1, 2, 3, 6])
    """
    nr = _check_int(rows, "topology.rows", 1)
    nc = _check_int(cols, "topology.cols", 1)
    w = _check_float(weight, "topology.weight")
    per = _check_bool(periodic, "topology.periodic")
    n = nr * nc
    r = np.repeat(np.arange(nr, dtype=np.int64), nc)
    c = np.tile(np.arange(nc, dtype=np.int64), nr)
    me = r * nc + c
    cand = np.empty((n, 4), dtype=np.int64)
    for k, (dr, dc) in enumerate(((-1, 0), (1, 0), (0, -1), (0, 1))):
        rr, cc = r + dr, c + dc
        if per:
            rr %= nr
            cc %= nc
            cand[:, k] = rr * nc + cc
        else:
            ok = (rr >= 0) & (rr < nr) & (cc >= 0) & (cc < nc)
            cand[:, k] = np.where(ok, rr * nc + cc, -1)
    cand[cand == me[:, None]] = -1
    cand.sort(axis=1)
    dup = np.zeros_like(cand, dtype=bool)
    dup[:, 1:] = cand[:, 1:] == cand[:, :-1]
    cand[dup] = -1
    valid = cand >= 0
    return _from_senders(
        "torus" if per else "grid",
        n,
        cand[valid],
        valid.sum(axis=1),
        w,
        {"rows": nr, "cols": nc, "periodic": per, "weight": w},
    )


def _bernoulli_positions(total: int, p: float, rng: np.random.Generator) -> np.ndarray:
    """Sorted positions in ``[0, total)`` kept independently with probability ``p``.

    Geometric skipping (Batagelj & Brandes 2005): ``O(kept)`` time and memory.
    """
    if total == 0 or p == 0.0:
        return np.zeros(0, dtype=np.int64)
    if p == 1.0:
        return np.arange(total, dtype=np.int64)
    mean = p * total
    chunk = int(mean + 6.0 * math.sqrt(mean) + 64)
    parts: list[np.ndarray] = []
    last = -1
    while True:
        gaps = np.minimum(rng.geometric(p, size=chunk), total + 1)
        pos = last + np.cumsum(gaps)
        beyond = pos >= total
        if beyond.any():
            parts.append(pos[: int(np.argmax(beyond))])
            break
        parts.append(pos)
        last = int(pos[-1])
    return np.concatenate(parts)


def erdos_renyi(
    n_subsystems: int, p: float, weight: float, *, seed: int, directed: bool = True
) -> Interconnection:
    """Erdos-Renyi ``G(N, p)`` network, ``O(N + E)`` time and memory.

    Directed: each ordered pair ``j -> i`` (``i != j``) is present independently with
    probability ``p``. Undirected: each unordered pair is present with probability ``p`` and
    feeds both ways (symmetric). The present pairs are drawn by geometric skipping over the
    row-major enumeration of all pairs, which is exactly Bernoulli(``p``) per pair and never
    forms anything of size ``N**2``.

    Parameters
    ----------
    n_subsystems : int
        ``N >= 1`` (at most ``2**31``).
    p : float
        Edge probability in ``[0, 1]``; mean in-degree ``p (N - 1)``.
    weight : float
        Uniform coupling weight.
    seed : int
        Seed of ``numpy.random.default_rng``; same seed, same graph.
    directed : bool, default True
        Directed or symmetric network.

    Returns
    -------
    Interconnection

    Examples
    --------
    >>> net = erdos_renyi(1000, 0.01, 1.0, seed=1, directed=False)
    >>> net.is_symmetric(), net == erdos_renyi(1000, 0.01, 1.0, seed=1, directed=False)
    (True, True)
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    if n > 2**31:
        raise TopologyError(f"topology.n_subsystems must be <= 2**31 for erdos_renyi, got {n}")
    prob = _check_prob(p, "topology.p")
    w = _check_float(weight, "topology.weight")
    sd = _check_int(seed, "topology.seed")
    dirc = _check_bool(directed, "topology.directed")
    rng = np.random.default_rng(sd)
    params = {"p": prob, "seed": sd, "directed": dirc, "weight": w}
    if dirc:
        pos = _bernoulli_positions(n * (n - 1), prob, rng)
        if n == 1:
            recv = send = pos
        else:
            recv, r = np.divmod(pos, n - 1)
            send = r + (r >= recv)
        counts = np.bincount(recv, minlength=n)
        return _from_senders("erdos_renyi", n, send, counts, w, params)
    # unordered pairs (a, b), b < a, enumerated as pos = a (a - 1) / 2 + b
    pos = _bernoulli_positions(n * (n - 1) // 2, prob, rng)
    a = np.floor((1.0 + np.sqrt(1.0 + 8.0 * pos.astype(np.float64))) / 2.0).astype(np.int64)
    a -= (a * (a - 1) // 2) > pos
    a += ((a + 1) * a // 2) <= pos
    b = pos - a * (a - 1) // 2
    recv = np.concatenate([a, b])
    send = np.concatenate([b, a])
    return _from_pairs("erdos_renyi", n, recv, send, np.full(recv.size, w), params)


def small_world(
    n_subsystems: int, k: int, beta: float, weight: float, *, seed: int
) -> Interconnection:
    """Watts-Strogatz small-world network (symmetric).

    Start from a ring lattice where every node is linked to its ``k / 2`` nearest neighbours
    on each side; each lattice edge ``(u, u + j)`` is then rewired with probability ``beta``
    to ``(u, v')`` with ``v'`` uniform among the nodes that are neither ``u``, the old
    endpoint, nor already linked to ``u`` (so no self loops or duplicates).

    Parameters
    ----------
    n_subsystems : int
        ``N >= 1``.
    k : int
        Even lattice degree, ``0 <= k <= N - 1``.
    beta : float
        Rewiring probability in ``[0, 1]``.
    weight : float
        Uniform coupling weight.
    seed : int
        Seed of ``numpy.random.default_rng``.

    Returns
    -------
    Interconnection

    Notes
    -----
    Vectorised: all rewired edges draw their new endpoint at once and conflicting draws are
    redrawn (a few rounds, then an exact per-edge draw among the allowed nodes). This is
    Watts-Strogatz up to the order in which conflicts are resolved, so graphs differ from
    networkx's for the same seed. An edge whose node is already linked to everybody keeps
    its endpoint (as in networkx); an edge waiting for rewiring keeps its old pair reserved.
    The number of undirected links is always ``N k / 2``.

    Examples
    --------
    >>> net = small_world(20, 4, 0.0, 1.0, seed=0)
    >>> net.senders(0)[0]
    array([ 1,  2, 18, 19])
    >>> small_world(20, 4, 0.3, 1.0, seed=0).n_edges
    80
    """
    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    kk = _check_int(k, "topology.k")
    if kk % 2 or kk > n - 1:
        raise TopologyError(f"topology.k must be even and <= N - 1 = {n - 1}, got {k!r}")
    b = _check_prob(beta, "topology.beta")
    w = _check_float(weight, "topology.weight")
    sd = _check_int(seed, "topology.seed")
    rng = np.random.default_rng(sd)
    params = {"k": kk, "beta": b, "seed": sd, "weight": w}
    half = kk // 2
    # lattice edges in networkx order: j outer, u inner
    u = np.tile(np.arange(n, dtype=np.int64), half)
    v = (u + np.repeat(np.arange(1, half + 1, dtype=np.int64), n)) % n
    if u.size and b > 0.0 and kk < n - 1:
        v = _rewire(n, u, v, rng.random(u.size) < b, rng)
    recv = np.concatenate([u, v])
    send = np.concatenate([v, u])
    return _from_pairs("small_world", n, recv, send, np.full(recv.size, w), params)


def _rewire(
    n: int, u: np.ndarray, v: np.ndarray, mask: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """New second endpoints for the undirected edges ``(u, v)`` selected by ``mask``.

    As in the sequential algorithm, an edge waiting to be rewired still occupies its old pair
    until it has found a new one, so nobody else can take that pair meanwhile.
    """

    def key(a: np.ndarray, c: np.ndarray) -> np.ndarray:
        return np.minimum(a, c) * n + np.maximum(a, c)

    def taken(keys: np.ndarray, table: np.ndarray) -> np.ndarray:
        if table.size == 0:
            return np.zeros(keys.shape, dtype=bool)
        pos = np.minimum(np.searchsorted(table, keys), table.size - 1)
        return table[pos] == keys

    v = v.copy()
    kept = np.sort(key(u[~mask], v[~mask]))
    pending = np.flatnonzero(mask)
    accepted = np.zeros(0, dtype=np.int64)
    for _ in range(_SMALL_WORLD_ROUNDS):
        if pending.size == 0:
            break
        uu, vv = u[pending], v[pending]
        reserved = np.sort(key(uu, vv))
        cand = rng.integers(0, n, size=pending.size)
        keys = key(uu, cand)
        ok = (cand != uu) & (cand != vv)
        ok &= ~taken(keys, kept) & ~taken(keys, accepted) & ~taken(keys, reserved)
        # among this round's candidates the first occurrence of a pair wins
        _, first = np.unique(np.where(ok, keys, -1 - np.arange(keys.size)), return_index=True)
        winner = np.zeros(keys.size, dtype=bool)
        winner[first] = True
        ok &= winner
        v[pending[ok]] = cand[ok]
        accepted = np.sort(np.concatenate([accepted, keys[ok]]))
        pending = pending[~ok]
    if pending.size:  # exact sequential fallback, only reached for dense or unlucky draws
        used = set(kept.tolist()) | set(accepted.tolist())
        used |= set(key(u[pending], v[pending]).tolist())
        for e in pending.tolist():
            a, old = int(u[e]), int(v[e])
            allowed = [
                x for x in range(n) if x not in (a, old) and min(a, x) * n + max(a, x) not in used
            ]
            if allowed:  # otherwise node a is linked to everybody: keep the edge (as networkx)
                new = int(allowed[rng.integers(len(allowed))])
                used.discard(min(a, old) * n + max(a, old))
                used.add(min(a, new) * n + max(a, new))
                v[e] = new
    return v


# ----------------------------------------------------------------------------------------------
# Edge lists
# ----------------------------------------------------------------------------------------------

_EDGE_COLUMNS = ("i", "j", "weight")


def _parse_index(text: str, where: str, column: str) -> int:
    s = text.strip()
    try:
        value = int(s)
    except ValueError:
        raise TopologyError(
            f"{where}: column {column!r} must be a non-negative integer (0-based subsystem "
            f"index), got {text!r}; write whole numbers such as 0, 1, 2"
        ) from None
    if value < 0:
        raise TopologyError(
            f"{where}: column {column!r} is negative ({value}); indices are "
            "0-based, so the first subsystem is 0"
        )
    return value


def _parse_weight(text: str, where: str, default: float | None) -> float:
    s = text.strip()
    if s == "":
        if default is None:
            raise TopologyError(f"{where}: empty weight; fill it in or pass default_weight")
        return default
    try:
        value = float(s)
    except ValueError:
        raise TopologyError(f"{where}: weight must be a real number, got {text!r}") from None
    if not math.isfinite(value):
        raise TopologyError(
            f"{where}: weight must be finite, got {text!r}; replace it with a finite number"
        )
    return value


def _read_edge_csv(path: Path, default: float | None) -> tuple[list, list, list, list]:
    src = str(path)
    if not path.is_file():
        raise TopologyError(f"{src}: edge-list file not found (topology.path)")
    ii: list[int] = []
    jj: list[int] = []
    ww: list[float] = []
    lines: list[int] = []
    with path.open(newline="", encoding="utf-8-sig") as fh:
        reader = csv.reader(fh)
        header: list[str] | None = None
        for row in reader:
            if not row or all(not cell.strip() for cell in row) or row[0].lstrip().startswith("#"):
                continue
            where = f"{src}: line {reader.line_num}"
            if header is None:
                header = [cell.strip().lower() for cell in row]
                unknown = [h for h in header if h not in _EDGE_COLUMNS]
                missing = [h for h in ("i", "j") if h not in header]
                if unknown or missing or len(set(header)) != len(header):
                    raise TopologyError(
                        f"{where}: bad header {row!r} (missing {missing}, unknown {unknown}); "
                        "the first line must be 'i,j,weight' (x_j enters subsystem i, 0-based)"
                    )
                if "weight" not in header and default is None:
                    raise TopologyError(
                        f"{where}: no 'weight' column; add it (header 'i,j,weight') or pass "
                        "default_weight"
                    )
                col = {h: k for k, h in enumerate(header)}
                continue
            if len(row) != len(header):
                raise TopologyError(
                    f"{where}: expected {len(header)} fields ({','.join(header)}), got {len(row)}"
                )
            ii.append(_parse_index(row[col["i"]], where, "i"))
            jj.append(_parse_index(row[col["j"]], where, "j"))
            ww.append(
                _parse_weight(row[col["weight"]], where, default)
                if "weight" in col
                else float(default)
            )  # type: ignore[arg-type]
            lines.append(reader.line_num)
    if header is None:
        raise TopologyError(
            f"{src}: empty edge-list file; expected a header 'i,j,weight' "
            "followed by one row per edge"
        )
    return ii, jj, ww, lines


def _read_edge_array(data: Any, default: float | None) -> tuple[np.ndarray, ...]:
    arr = np.asarray(data)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise TopologyError(
            f"edge array must have shape (E, 2) or (E, 3) with columns "
            f"i, j[, weight], got {arr.shape}"
        )
    if arr.dtype.kind not in "biuf":
        raise TopologyError(f"edge array must be numeric, got dtype {arr.dtype}")
    if arr.shape[1] == 2 and default is None:
        raise TopologyError("edge array has no weight column; add one or pass default_weight")
    idx = arr[:, :2]
    if idx.dtype.kind == "f":
        bad = ~np.isfinite(idx) | (idx != np.round(idx))
        if bad.any():
            r = int(np.argmax(bad.any(axis=1)))
            raise TopologyError(
                f"edge array: row {r}: indices must be integers, got {idx[r].tolist()}"
            )
    ij = idx.astype(np.int64)
    neg = ij < 0
    if neg.any():
        r = int(np.argmax(neg.any(axis=1)))
        raise TopologyError(
            f"edge array: row {r}: negative index {ij[r].tolist()}; indices "
            "are 0-based, so the first subsystem is 0"
        )
    if arr.shape[1] == 3:
        w = arr[:, 2].astype(np.float64)
        nonfinite = ~np.isfinite(w)
        if nonfinite.any():
            r = int(np.argmax(nonfinite))
            raise TopologyError(f"edge array: row {r}: weight must be finite, got {w[r]}")
    else:
        w = np.full(arr.shape[0], float(default), dtype=np.float64)  # type: ignore[arg-type]
    return ij[:, 0], ij[:, 1], w, np.arange(arr.shape[0])


def from_edge_list(
    path_or_array: str | os.PathLike | np.ndarray,
    n_subsystems: int | None = None,
    *,
    default_weight: float | None = None,
) -> Interconnection:
    """Network from an edge list: a CSV file ``i,j,weight`` or an ``(E, 2|3)`` array.

    Each row means ``x_j`` enters subsystem ``i`` with weight ``weight`` (0-based indices).

    Parameters
    ----------
    path_or_array : str, os.PathLike or array_like
        CSV file with header ``i,j,weight`` (any column order; ``weight`` optional when
        ``default_weight`` is given; blank lines and lines starting with ``#`` are skipped),
        or an array whose columns are ``i, j[, weight]``.
    n_subsystems : int, optional
        ``N``; inferred as ``max(i, j) + 1`` when omitted.
    default_weight : float, optional
        Weight of rows without one (missing column or empty cell).

    Returns
    -------
    Interconnection
        Sparse network named ``"edge_list"``.

    Raises
    ------
    TopologyError
        Naming the file and line (or array row) and the fix, for a missing file, empty file,
        bad header or missing columns, non-integer, negative or out-of-range indices, self
        loops, duplicate edges and non-finite weights.

    Examples
    --------
    >>> net = from_edge_list(np.array([[1, 0, 0.5], [2, 0, 0.25]]), 4)
    >>> net.n_subsystems, net.senders(2)
    (4, (array([0]), array([0.25])))
    """
    default = None if default_weight is None else _check_float(default_weight, "default_weight")
    n_given = None if n_subsystems is None else _check_int(n_subsystems, "topology.n_subsystems", 1)
    if isinstance(path_or_array, str | os.PathLike):
        path = Path(path_or_array)
        src = str(path)
        ii, jj, ww, ln = _read_edge_csv(path, default)
        recv = np.asarray(ii, dtype=np.int64)
        send = np.asarray(jj, dtype=np.int64)
        weights = np.asarray(ww, dtype=np.float64)
        lines = np.asarray(ln, dtype=np.int64)

        def locate(k: int) -> str:
            return f"{src}: line {int(lines[k])}"

        params: dict[str, Any] = {"path": src}
    else:
        recv, send, weights, lines = _read_edge_array(path_or_array, default)

        def locate(k: int) -> str:
            return f"edge array: row {k}"

        params = {"source": "array"}
    params.update({"n_subsystems": n_given, "default_weight": default})

    if recv.size == 0 and n_given is None:
        raise TopologyError(
            f"{params.get('path', 'edge array')}: no edges, so N cannot be "
            "inferred; add edge rows or pass n_subsystems"
        )
    n = n_given if n_given is not None else int(max(recv.max(), send.max())) + 1
    if recv.size:
        out = (recv >= n) | (send >= n)
        if out.any():
            k = int(np.argmax(out))
            raise TopologyError(
                f"{locate(k)}: index out of range (i={int(recv[k])}, "
                f"j={int(send[k])}) for N = {n} subsystems (valid 0..{n - 1}); "
                "fix the index or pass a larger n_subsystems"
            )
        loops = recv == send
        if loops.any():
            k = int(np.argmax(loops))
            raise TopologyError(
                f"{locate(k)}: self loop i = j = {int(recv[k])}; a subsystem "
                "does not feed itself (internal inputs need i != j), remove "
                "this row"
            )
        keys = recv * n + send
        order = np.argsort(keys, kind="stable")
        dup = keys[order][1:] == keys[order][:-1]
        if dup.any():
            first = np.flatnonzero(dup)
            pairs = [(int(order[d]), int(order[d + 1])) for d in first]
            k0, k1 = min(pairs, key=lambda pr: pr[1])
            raise TopologyError(
                f"{locate(k1)}: duplicate edge i={int(recv[k1])}, "
                f"j={int(send[k1])} (first given at {locate(k0)}); keep one "
                "row per edge and add the weights if needed"
            )
    return _from_pairs("edge_list", n, recv, send, weights, params)


# ----------------------------------------------------------------------------------------------
# Registry
# ----------------------------------------------------------------------------------------------

TOPOLOGIES: tuple[str, ...] = (
    "fully_connected",
    "ring",
    "line",
    "star",
    "binary_tree",
    "grid",
    "torus",
    "erdos_renyi",
    "small_world",
    "edge_list",
)

_ALLOWED_PARAMS: dict[str, tuple[str, ...]] = {
    "fully_connected": (),
    "ring": (),
    "line": (),
    "star": (),
    "binary_tree": (),
    "grid": ("rows", "cols", "periodic"),
    "torus": ("rows", "cols"),
    "erdos_renyi": ("p", "mean_degree", "seed", "directed"),
    "small_world": ("k", "beta", "seed"),
    "edge_list": ("path",),
}


def _grid_shape(n: int, rows: Any, cols: Any) -> tuple[int, int]:
    if rows is None and cols is None:
        side = math.isqrt(n)
        if side * side != n:
            raise TopologyError(
                f"topology.rows/topology.cols: N = {n} is not a perfect square; "
                "give rows and cols with rows * cols = N"
            )
        return side, side
    if rows is None or cols is None:
        given_key, given = ("topology.rows", rows) if cols is None else ("topology.cols", cols)
        g = _check_int(given, given_key, 1)
        if n % g:
            raise TopologyError(f"{given_key} = {g} does not divide topology.n_subsystems = {n}")
        return (g, n // g) if cols is None else (n // g, g)
    nr = _check_int(rows, "topology.rows", 1)
    nc = _check_int(cols, "topology.cols", 1)
    if nr * nc != n:
        raise TopologyError(
            f"topology.rows * topology.cols = {nr} * {nc} = {nr * nc} must equal "
            f"topology.n_subsystems = {n}"
        )
    return nr, nc


def build_topology(
    name: str, n_subsystems: int | None, weight: float | None, **params: Any
) -> Interconnection:
    """Build a topology by name (the ``topology`` config group).

    Parameters
    ----------
    name : str
        One of :data:`TOPOLOGIES` (case-insensitive; ``-`` and spaces count as ``_``).
    n_subsystems : int or None
        ``N``; must match ``rows * cols`` for grids. May be ``None`` for ``edge_list``
        (inferred from the file).
    weight : float or None
        Uniform weight; for ``edge_list`` it is the default weight of rows without one and
        may be ``None``.
    **params
        ``grid``: ``rows``, ``cols`` (either, both or none: square ``N``), ``periodic``;
        ``torus``: ``rows``, ``cols``; ``erdos_renyi``: ``p`` or ``mean_degree``
        (``p = mean_degree / (N - 1)``), ``seed`` (default 0), ``directed`` (default True);
        ``small_world``: ``k``, ``beta``, ``seed`` (default 0); ``edge_list``: ``path``.

    Returns
    -------
    Interconnection

    Raises
    ------
    TopologyError
        Unknown name (listing the known ones), unknown or missing parameters, or invalid
        values, naming the parameter (``topology.n_subsystems``, ``topology.p``, ...).

    Examples
    --------
    >>> build_topology("binary_tree", 7, 0.01).senders(6)[0]
    array([2])
    >>> build_topology("torus", 9, 1.0).in_degree().tolist()
    [4, 4, 4, 4, 4, 4, 4, 4, 4]
    >>> build_topology("hypercube", 8, 1.0)
    Traceback (most recent call last):
        ...
    ddism_lab.topology.TopologyError: unknown topology.name 'hypercube'; known: fully_connected, \
ring, line, star, binary_tree, grid, torus, erdos_renyi, small_world, edge_list
    """
    if not isinstance(name, str):
        raise TopologyError(f"topology.name must be a string, got {name!r}")
    key = name.strip().lower().replace("-", "_").replace(" ", "_")
    if key not in TOPOLOGIES:
        raise TopologyError(f"unknown topology.name {name!r}; known: {', '.join(TOPOLOGIES)}")
    allowed = _ALLOWED_PARAMS[key]
    extra = sorted(set(params) - set(allowed))
    if extra:
        accepted = ", ".join(f"topology.{p}" for p in allowed) or "none"
        raise TopologyError(
            f"unknown parameter(s) {', '.join('topology.' + e for e in extra)} "
            f"for topology {key!r}; accepted: {accepted}"
        )

    if key == "edge_list":
        if params.get("path") is None:
            raise TopologyError("topology.path is required for edge_list")
        return from_edge_list(params["path"], n_subsystems, default_weight=weight)

    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    if weight is None:
        raise TopologyError(f"topology.weight is required for {key}")
    if key in ("fully_connected", "ring", "line", "star", "binary_tree"):
        simple: dict[str, Callable[[int, float], Interconnection]] = {
            "fully_connected": fully_connected,
            "ring": ring,
            "line": line,
            "star": star,
            "binary_tree": binary_tree,
        }
        return simple[key](n, weight)
    if key in ("grid", "torus"):
        nr, nc = _grid_shape(n, params.get("rows"), params.get("cols"))
        periodic = True if key == "torus" else params.get("periodic", False)
        return grid(nr, nc, weight, periodic=periodic)
    seed = params.get("seed", 0)
    if key == "erdos_renyi":
        p, mean_degree = params.get("p"), params.get("mean_degree")
        if (p is None) == (mean_degree is None):
            raise TopologyError(
                "erdos_renyi needs exactly one of topology.p and topology.mean_degree"
            )
        if mean_degree is not None:
            md = _check_float(mean_degree, "topology.mean_degree")
            if md < 0 or (n > 1 and md > n - 1):
                raise TopologyError(
                    f"topology.mean_degree must lie in [0, N - 1 = {n - 1}], got {mean_degree!r}"
                )
            p = md / (n - 1) if n > 1 else 0.0
        return erdos_renyi(n, p, weight, seed=seed, directed=params.get("directed", True))
    # small_world
    for req in ("k", "beta"):
        if params.get(req) is None:
            raise TopologyError(f"topology.{req} is required for small_world")
    return small_world(n, params["k"], params["beta"], weight, seed=seed)
