"""The :class:`Interconnection` object and the parameter checks every topology family shares.

See :mod:`ddism_lab.topology` for the model (receivers, senders, CSR storage, the all-to-all
operator) and the two reductions the small-gain test of Section IV needs.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp

from ddism_lab.errors import TopologyError

__all__ = ["TopologyError", "Interconnection", "MAX_DENSE_ALL_TO_ALL"]

#: Largest ``N`` for which an all-to-all network may be materialised edge by edge.
MAX_DENSE_ALL_TO_ALL = 5000

_KINDS = ("sparse", "all_to_all")
_CACHE_KEYS = ("_csr", "_row_ids")


# TopologyError is defined in ddism_lab.errors (one exception module, a ConfigurationError) and
# re-exported here; its public home (messages, pickles) is ddism_lab.topology.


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
        >>> from ddism_lab.topology import fully_connected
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
        >>> from ddism_lab.topology import star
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
        >>> from ddism_lab.topology import star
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
        >>> from ddism_lab.topology import fully_connected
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
        >>> from ddism_lab.topology import line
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
        >>> from ddism_lab.topology import fully_connected, ring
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
        >>> from ddism_lab.topology import ring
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
        >>> from ddism_lab.topology import grid, ring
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
        >>> from ddism_lab.topology import fully_connected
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
        >>> from ddism_lab.topology import line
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
        >>> from ddism_lab.topology import ring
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
        >>> from ddism_lab.topology import fully_connected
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
        >>> from ddism_lab.topology import star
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
