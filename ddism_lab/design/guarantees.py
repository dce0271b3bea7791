"""A-posteriori check of the network CLF condition at sampled states (designer side, data only).

The compositional theorem of the paper (Theorem ``comp``, eq. ``comp con``; "Theorem 3" in the
rest of this project, Theorem 4 in the paper's own numbering) promises
``L V(x) <= -kappa V(x)`` for the nominal network with ``V = sum_i x_i' P_i x_i`` (eq. ``New9``,
the CLF condition ``clf-con2-network``). Its proof chains three steps, each a bound:

1. the ISS inequality of each subsystem (eq. ``ISS-con2``, from the LMI of eq. ``thm4``), which
   holds exactly only where the nonlinear part of the data-based closed loop is cancelled
   (eq. ``thm1``: ``(X+ - D W) G_2 = 0``); the returned numbers leave a residual that multiplies
   ``M_i(x_i)`` and so grows with the state;
2. Young's inequality on the coupling, ``2 x_i' P_i D_i w_i <= x_i' P_i D_i D_i' P_i x_i / rho_i +
   rho_i |w_i|^2`` with the design's ``rho_i``;
3. ``rho_i |w_i|^2 = sum_j rho_i |x_j|^2 <= sum_j rho_i / alpha1_j V_j(x_j)`` over the senders.

Steps 2-3 give, with the data-based nominal closed loop of eq. ``lemma_closed``
(``x_i' = F_i Z_i(x_i) + D_i w_i``, ``F_i = (X_i^+ - D_i W_i) G_i``),

    L V(x) <= sum_j V_j(x_j) [a_j(x_j) + r_j],
    a_j(x) = (2 x' P_j F_j Z_j(x) + x' P_j D_j D_j' P_j x / rho_j) / (x' P_j x),
    r_j = sum_{i receives x_j} rho_i / alpha1_j  (= Xi_j + kappa_j, eq. ``comp con``),

so the network condition holds on a box as soon as ``a_j(x_j) + r_j <= -kappa`` for every
subsystem ``j`` and every ``x_j`` in it. This module evaluates that inequality at sampled states
(the ``2^n`` corners of the box and ``n_samples`` states at log-uniform scales from
``1e-6 box`` to ``box``, drawn per subsystem from the seed and its index only) with the numbers
the design returned -- ``F_i, P_i``, the known ``D_i`` and the dictionary -- and reports

* the **network margin** ``-kappa - max_x a_j(x) - r_j`` (>= 0: the CLF decays at the
  certified rate at every sampled state of subsystem ``j``),
* the **ISS margin** ``-kappa_j - max_x a_j(x)`` (>= 0: eq. ``ISS-con2`` with the design's
  ``kappa_j`` holds there),

their worst values, the subsystem and the sampled state where they occur. It is a sampled
check, not a proof over the box; it catches what the LMI cannot see, e.g. a cancellation
residual of ``G_2`` times ``x1^2 = 2.5e11`` from the paper's ``[-5e5, 5e5]``.

Examples
--------
>>> import numpy as np
>>> X = sample_box_states(np.array([0, 1]), 2, 5.0, n_samples=8, seed=0)
>>> X.shape, bool(np.abs(X).max() <= 5.0)
((2, 12, 2), True)
>>> np.array_equal(X[1], sample_box_states(np.array([1]), 2, 5.0, n_samples=8, seed=0)[0])
True
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the designer's dictionary (no plant, no data module)
    from ddism_lab.dictionary import Dictionary

__all__ = ["CLFCheck", "sample_box_states", "local_rates", "check_network_clf"]


@dataclass
class CLFCheck:
    """Outcome of :func:`check_network_clf`.

    Attributes
    ----------
    box : float
        Half-width of the sampled box ``|x_ij| <= box``.
    n_states_sampled : int
        Sampled states per subsystem (corners included).
    kappa : float
        The network rate checked (the certificate's ``kappa``).
    max_rate : ndarray (S,)
        ``max_x a_j(x)`` per subsystem (NaN for subsystems without a design).
    network_margin, iss_margin : ndarray (S,)
        ``-kappa - max_rate - r_j`` and ``-kappa_j - max_rate``.
    worst_state : ndarray (S, n)
        Sampled state where ``a_j`` is largest.
    index : ndarray (S,)
        Global subsystem indices.
    """

    box: float
    n_states_sampled: int
    kappa: float
    max_rate: np.ndarray
    network_margin: np.ndarray
    iss_margin: np.ndarray
    worst_state: np.ndarray
    index: np.ndarray

    @property
    def ok(self) -> bool:
        """Every checked subsystem has a network margin >= 0 (and at least one was checked)."""
        m = self.network_margin[np.isfinite(self.network_margin)]
        return bool(m.size > 0 and m.min() >= 0.0)

    def to_dict(self) -> dict:
        """JSON-able summary for ``metrics.json``."""
        fin = np.isfinite(self.network_margin)
        out: dict = {
            "box": self.box,
            "states_per_subsystem": self.n_states_sampled,
            "kappa": self.kappa,
            "n_checked": int(fin.sum()),
            "ok": self.ok,
        }
        if not fin.any():
            return {**out, "worst_margin": None, "worst_subsystem": None, "n_violations": None}
        j = int(np.nanargmin(np.where(fin, self.network_margin, np.inf)))
        k = int(np.nanargmin(np.where(np.isfinite(self.iss_margin), self.iss_margin, np.inf)))
        return {
            **out,
            "worst_margin": float(self.network_margin[j]),
            "worst_subsystem": int(self.index[j]),
            "worst_state": [float(v) for v in self.worst_state[j]],
            "worst_rate": float(self.max_rate[j]),
            "n_violations": int((self.network_margin[fin] < 0).sum()),
            "worst_iss_margin": float(self.iss_margin[k]),
            "worst_iss_subsystem": int(self.index[k]),
        }


def sample_box_states(
    index: np.ndarray, n: int, box: float, *, n_samples: int = 64, seed: int = 0
) -> np.ndarray:
    """Sampled states of each subsystem in ``|x_ij| <= box``: corners, then random states.

    Parameters
    ----------
    index : ndarray of int, shape (S,)
        Global subsystem indices (each seeds its own draw: independent of shards).
    n : int
        States per subsystem.
    box : float
        Half-width of the box (> 0).
    n_samples : int
        Random states per subsystem: a direction uniform on the box's surface (one coordinate at
        ``+-1``, the others uniform) times a scale log-uniform in ``[1e-6, 1]``, times ``box``.
    seed : int
        Root seed (with the subsystem's index, the only input of its draw: counter-based).

    Returns
    -------
    ndarray, shape (S, 2**n + n_samples, n)
    """
    if not (np.isfinite(box) and box > 0):
        raise ValueError(f"the CLF check box must be a positive number, got {box!r}")
    index = np.asarray(index, dtype=np.int64)
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=n)))
    out = np.empty((index.size, corners.shape[0] + n_samples, n))
    out[:, : corners.shape[0]] = corners
    q = np.arange(n_samples)[None, :]
    i = index[:, None]
    d = np.stack([2.0 * _uniform(seed, i, q, c) - 1.0 for c in range(n)], axis=-1)  # (S, Q, n)
    face = np.minimum((_uniform(seed, i, q, n) * n).astype(np.int64), n - 1)
    onface = np.arange(n)[None, None, :] == face[:, :, None]
    d = np.where(onface, np.where(d < 0, -1.0, 1.0), d)
    scale = 10.0 ** (-6.0 * _uniform(seed, i, q, n + 1))
    out[:, corners.shape[0] :] = d * scale[:, :, None]
    return out * box


def _uniform(seed: int, i: np.ndarray, q: np.ndarray, stream: int) -> np.ndarray:
    """Counter-based uniforms in [0, 1) from (seed, subsystem, sample, stream) (splitmix64).

    Vectorised and independent of how subsystems are grouped: one subsystem's draw depends on
    its index only.
    """
    with np.errstate(over="ignore"):
        z = (
            np.uint64(int(seed) & 0xFFFFFFFFFFFFFFFF) * np.uint64(0x9E3779B97F4A7C15)
            + np.asarray(i, np.uint64) * np.uint64(0xD1B54A32D192ED03)
            + np.asarray(q, np.uint64) * np.uint64(0xABC98388FB8FAC03)
            + np.uint64(stream + 1) * np.uint64(0x8CB92BA72F3D8DD7)
        )
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) * (1.0 / 9007199254740992.0)


def local_rates(
    F: np.ndarray, P: np.ndarray, DDt: np.ndarray, rho: np.ndarray, Z: np.ndarray, X: np.ndarray
) -> np.ndarray:
    """``a_j(x)`` of the module docstring at the given states.

    Parameters
    ----------
    F : ndarray (S, n, z)
        Data-based closed loops ``(X+ - D W) G`` (eq. ``lemma_closed``).
    P : ndarray (S, n, n)
        ``P_i = Phi_i^-1``.
    DDt : ndarray (S, n, n)
        ``D_i D_i'`` of the full internal-input matrices.
    rho : ndarray (S,)
        ``rho_i`` of the design (0 where ``D_i = 0``).
    Z : ndarray (S, Q, z)
        Dictionary at the states.
    X : ndarray (S, Q, n)
        States.

    Returns
    -------
    ndarray (S, Q)
    """
    PX = np.einsum("sab,sqb->sqa", P, X)
    V = np.einsum("sqa,sqa->sq", X, PX)
    drift = np.einsum("saz,sqz->sqa", F, Z)
    lie = 2.0 * np.einsum("sqa,sqa->sq", PX, drift)
    with np.errstate(invalid="ignore", divide="ignore"):
        coup = np.einsum("sqa,sab,sqb->sq", PX, DDt, PX)
        coup = np.where(rho[:, None] > 0, coup / rho[:, None], 0.0)
        return (lie + coup) / V


def check_network_clf(
    index: np.ndarray,
    F: np.ndarray,
    P: np.ndarray,
    DDt: np.ndarray,
    rho: np.ndarray,
    kappa_i: np.ndarray,
    Xi: np.ndarray,
    ok: np.ndarray,
    dictionary: Dictionary,
    *,
    kappa: float,
    box: float,
    n_samples: int = 64,
    seed: int = 0,
) -> CLFCheck:
    """Evaluate the network CLF inequality of the module docstring for a set of subsystems.

    Parameters
    ----------
    index : ndarray (S,)
        Global indices of the subsystems.
    F, P, DDt, rho : see :func:`local_rates`.
    kappa_i : ndarray (S,)
        The design's ``kappa_i``.
    Xi : ndarray (S,)
        ``Xi_j`` of eq. ``comp con`` (so ``r_j = Xi_j + kappa_j``).
    ok : ndarray of bool (S,)
        Which subsystems have a design (others are reported as NaN).
    dictionary : Dictionary
        The designer's dictionary ``Z_i`` (``transform``).
    kappa : float
        The network's certified rate.
    box, n_samples, seed : see :func:`sample_box_states`.

    Returns
    -------
    CLFCheck
    """
    index = np.asarray(index, dtype=np.int64)
    S, n = P.shape[0], P.shape[1]
    ok = np.asarray(ok, bool) & np.isfinite(Xi)
    max_rate = np.full(S, np.nan)
    worst = np.full((S, n), np.nan)
    Q = 2**n + n_samples
    rows = np.flatnonzero(ok)
    if rows.size:
        X = sample_box_states(index[rows], n, box, n_samples=n_samples, seed=seed)
        Z = dictionary.transform(X)
        a = local_rates(
            np.asarray(F[rows], float),
            np.asarray(P[rows], float),
            DDt[rows],
            np.asarray(rho[rows], float),
            Z,
            X,
        )
        a = np.where(np.isfinite(a), a, np.inf)  # a NaN rate is a failure, not a pass
        k = np.argmax(a, axis=1)
        max_rate[rows] = a[np.arange(rows.size), k]
        worst[rows] = X[np.arange(rows.size), k]
    inflow = np.asarray(Xi, float) + np.asarray(kappa_i, float)
    return CLFCheck(
        box=float(box),
        n_states_sampled=Q,
        kappa=float(kappa),
        max_rate=max_rate,
        network_margin=np.where(ok, -float(kappa) - max_rate - inflow, np.nan),
        iss_margin=np.where(ok, -np.asarray(kappa_i, float) - max_rate, np.nan),
        worst_state=worst,
        index=index,
    )
