"""Lemmas 1 and 3: data-based ``B_i``, sliding variable and the ISM gain ``Theta_i``.

With ``Q_i`` solving ``Delta_i = bar Delta_i Q_i`` (eq. ``lemma_eq2``) the input matrix is
(eq. ``lemma_B``)

    B_i = (X^+ - (bar X^+ - D bar W) Q - D W) U^+,    U^+ = U' (U U')^-1.

The sliding variable is ``sigma = C x + zeta`` (eq. ``integral sliding variable``) with the
data-based transient function (eq. ``transient_new``)

    zeta' = -C ((X^+ - D W) G Z(x) + D w),    zeta(0) = -C x(0),

and the unit-vector law ``u_ISM = -Theta sigma / |sigma|`` (eq. ``ISM_U``; ``sign`` for m = 1).
Lemma 3 (eq. ``Theta``) asks ``Theta > Gamma lambda_max(CB) / lambda_min(CB)``. For a
non-symmetric ``C B`` (m > 1) the proof's two bounds are ``sigma' CB sigma >=
lambda_min(sym(CB)) |sigma|^2`` and ``|gamma' (CB)' sigma| <= ||CB|| Gamma |sigma|``, so we use
``||CB|| / lambda_min(sym(CB))``, which equals the paper's ratio when ``CB`` is symmetric.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ddism_lab.design.status import HINTS, Status

__all__ = [
    "ISMSettings",
    "ISMDesign",
    "estimate_B",
    "choose_C",
    "design_ism",
    "C_RULES",
    "sliding_mismatch_bound",
    "rounding_mismatch_bound",
    "precision_prescreen",
    "data_gains",
    "b_disagreement",
    "ism_margin_batch",
    "region_samples",
    "noise_level",
]

C_RULES = ("auto", "fixed", "pseudo_inverse", "transpose")


from ddism_lab.errors import ISMSettingsError  # noqa: E402 - defined in ddism_lab.errors


@dataclass(frozen=True)
class ISMSettings:
    """Settings of the ISM design (the ``ism`` config group).

    Parameters
    ----------
    c_rule : {"auto", "fixed", "pseudo_inverse", "transpose"}
        ``fixed`` uses ``C`` as given (the paper's ``[1 1]``); ``pseudo_inverse`` uses
        ``C = (B'B)^-1 B'`` of the estimate (``C B = I``); ``transpose`` uses ``C = B'``.
        ``auto`` (the default) fits any ``n_i`` and ``m_i``: ``C`` as given where it has the
        subsystem's shape ``(m, n)`` and ``C B_i`` is positive definite (with ``C`` unset, the
        paper's ``[1 1]`` for a 2-state, single-input subsystem), else the data-based
        ``pseudo_inverse``. The config refuses an explicit ``ism.C`` of the wrong shape.
    C : list of list of float or None
        The fixed ``C_i`` (m x n).
    theta_margin : float
        Relative margin over the bound of eq. ``Theta`` (0.005 gives the paper's 20.1 for 20).
        A plant without perturbation (``gamma_bound = 0``) needs only ``Theta_i > 0`` (Lemma 3:
        ``sigma' sigma_dot <= -Theta_i lambda_min(sym C_i B_i) |sigma|``); it gets ``Theta_i =
        ||C_i B_i|| / lambda_min(sym C_i B_i)`` (eq. ``Theta``'s gain for a unit bound: a tiny
        ``Theta_i`` would make the sampled loop's band ``h |C_i B_i| Theta_i`` as small as the
        rounding of ``sigma``).
    boundary_layer : float
        Width of the optional boundary layer (0 = the paper's discontinuous law).
    b_estimator : {"lemma", "joint"}
        ``lemma``: eq. ``lemma_B`` (the paper), checked against the joint least squares of both
        trajectories; ``joint`` (beyond the paper, for noisy data): the joint least-squares
        estimate itself (both trajectories in one regression), the disagreement only reported.
    region : float
        Half-width of the box of states ``|x_ij| <= region`` from which the ISM must hold the
        sliding band (the paper's ``5e5``); 0 switches the precision screen off. See
        :func:`sliding_mismatch_bound`.
    region_safety : float
        The screen accepts a subsystem when its predicted mismatch is below
        ``eta_i / region_safety`` (the prediction is a root-sum-square estimate, not a bound).
    theta_rule : {"paper", "robust"}
        ``paper``: eq. ``Theta``, ``Theta_i lambda_min(sym C_i B_i) > Gamma_i ||C_i B_i||``, and the
        precision screen above. ``robust`` (beyond the paper, for noisy data; needs
        ``region > 0``): the predicted mismatch ``delta_i`` over the box (noise-aware, see
        :func:`sliding_mismatch_bound`) is carried into the gain,
        ``Theta_i = (1 + theta_margin) (Gamma_i ||C_i B_i|| + region_safety delta_i) /
        lambda_min(sym C_i B_i)``. Lemma 3's argument then holds with the mismatch as an extra
        matched disturbance: ``sigma' = C B (u^ISM + gamma) + delta`` with ``|delta| <=
        region_safety delta_i`` gives ``sigma' sigma <= -(Theta lambda_min - Gamma ||CB|| -
        region_safety delta_i) |sigma| < 0``, so the sliding mode is reached and kept over the box
        (the band grows with ``Theta_i``).
    prescreen : bool
        With ``region > 0`` and ``theta_rule=paper``: evaluate the screen's rounding term with
        the data-only part of ``G_i`` (:func:`rounding_mismatch_bound`) before the SDP and send
        the subsystems it rejects straight back to Algorithm 1 (no SDP on data that cannot pass).
        The subsystems it keeps go through the full screen with the returned numbers, so the
        guarantee is the same either way; ``false`` solves every SDP first (the older path).
    """

    c_rule: str = "auto"
    C: tuple[tuple[float, ...], ...] | None = ((1.0, 1.0),)
    theta_margin: float = 0.005
    boundary_layer: float = 0.0
    b_estimator: str = "lemma"
    region: float = 0.0
    region_safety: float = 5.0
    theta_rule: str = "paper"
    prescreen: bool = True

    def __post_init__(self) -> None:
        if self.theta_rule not in ("paper", "robust"):
            raise ISMSettingsError(
                f"ism.theta_rule={self.theta_rule!r}; choose one of ('paper', 'robust')"
            )
        if self.theta_rule == "robust" and not self.region > 0:
            raise ISMSettingsError(
                "ism.theta_rule=robust needs ism.region > 0 (the box over which the mismatch "
                "is bounded and carried into Theta_i)"
            )
        if not (np.isfinite(self.region) and self.region >= 0):
            raise ISMSettingsError(
                f"ism.region must be a finite number >= 0 (0 = no precision screen), "
                f"got {self.region!r}"
            )
        if not (np.isfinite(self.region_safety) and self.region_safety >= 1):
            raise ISMSettingsError(f"ism.region_safety must be >= 1, got {self.region_safety!r}")
        if self.b_estimator not in ("lemma", "joint"):
            raise ISMSettingsError(
                f"ism.b_estimator={self.b_estimator!r}; choose one of ('lemma', 'joint')"
            )
        if self.c_rule not in C_RULES:
            raise ISMSettingsError(f"ism.c_rule={self.c_rule!r}; choose one of {C_RULES}")
        if self.c_rule == "fixed" and self.C is None:
            raise ISMSettingsError("ism.c_rule=fixed needs ism.C (an m x n matrix)")
        if not (np.isfinite(self.theta_margin) and self.theta_margin > 0):
            raise ISMSettingsError(
                f"ism.theta_margin must be > 0 (Theta must strictly exceed the bound of eq. "
                f"Theta), got {self.theta_margin!r}"
            )
        if self.boundary_layer < 0:
            raise ISMSettingsError(f"ism.boundary_layer must be >= 0, got {self.boundary_layer!r}")


@dataclass
class ISMDesign:
    """ISM design of one subsystem."""

    status: Status
    message: str
    B_hat: np.ndarray
    C: np.ndarray
    CB: np.ndarray
    Theta: float
    theta_bound: float
    CB_min_eig: float
    res_Q: float
    res_B: float = float("nan")


def estimate_B(
    Delta: np.ndarray,
    Deltabar: np.ndarray,
    E: np.ndarray,
    Ebar: np.ndarray,
    U: np.ndarray,
    pinv_bar: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Data-based ``B_i`` (eq. ``lemma_B``) with ``Q_i`` from eq. ``lemma_eq2``.

    ``E = X^+ - D W`` and ``Ebar = bar X^+ - D bar W``. Works on one subsystem or a stack
    (leading axis S). Returns ``(B_hat, relative max-abs residual of Delta = Delta_bar Q)``.
    ``pinv_bar``: ``np.linalg.pinv(Deltabar, rcond=1e-15)`` if already at hand.
    """
    if pinv_bar is None:
        pinv_bar = np.linalg.pinv(Deltabar, rcond=1e-15)
    Q = pinv_bar @ Delta  # Delta = Delta_bar Q (min-norm Q)
    res_Q = np.abs(Deltabar @ Q - Delta).max(axis=(-1, -2)) / np.maximum(
        np.abs(Delta).max(axis=(-1, -2)), 1e-300
    )
    Ut = np.swapaxes(U, -1, -2)
    Upinv = Ut @ np.linalg.inv(U @ Ut)  # right pseudo-inverse U^dagger
    return (E - Ebar @ Q) @ Upinv, res_Q


def choose_C(B_hat: np.ndarray, settings: ISMSettings) -> np.ndarray:
    """``C_i`` by the configured rule (one ``B_hat`` (n, m) or a stack (S, n, m))."""
    n, m = B_hat.shape[-2:]
    Bt = np.swapaxes(B_hat, -1, -2)
    if settings.c_rule == "auto":
        C_fix = None if settings.C is None else np.asarray(settings.C, dtype=float)
        if C_fix is None and (m, n) == (1, 2):
            C_fix = np.ones((1, 2))  # the paper's C_i = [1 1]
        C_pi = np.linalg.solve(Bt @ B_hat, Bt)
        if C_fix is None or C_fix.shape != (m, n):
            return C_pi
        CB = C_fix @ B_hat
        with np.errstate(all="ignore"):
            pd = np.linalg.eigvalsh(0.5 * (CB + np.swapaxes(CB, -1, -2)))[..., 0] > 0
        C_fix = np.broadcast_to(C_fix, (*B_hat.shape[:-2], m, n))
        return np.where(np.asarray(pd)[..., None, None], C_fix, C_pi)
    if settings.c_rule == "fixed":
        C = np.asarray(settings.C, dtype=float)
        if C.shape != (m, n):
            raise ISMSettingsError(
                f"ism.C has shape {C.shape} but the subsystem needs (m, n) = ({m}, {n}); "
                f"give an (m, n) ism.C or choose ism.c_rule from {C_RULES} (auto and "
                "pseudo_inverse fit any shape)"
            )
        return np.broadcast_to(C, (*B_hat.shape[:-2], m, n)).copy()
    if settings.c_rule == "pseudo_inverse":
        return np.linalg.solve(Bt @ B_hat, Bt)
    return Bt.copy()


@dataclass
class ISMBatch:
    """ISM design of a stack of subsystems (leading axis S)."""

    status: np.ndarray
    messages: list[str]
    B_hat: np.ndarray
    C: np.ndarray
    CB: np.ndarray
    Theta: np.ndarray
    theta_bound: np.ndarray
    CB_min_eig: np.ndarray
    res_Q: np.ndarray
    res_B: np.ndarray
    check_B: bool = True
    #: ``res_B`` left to the caller (``design_ism_batch(defer_check=True)``)
    deferred: bool = False

    def take(self, rows: np.ndarray) -> ISMBatch:
        """The designs of ``rows`` (an index or boolean mask over the stack)."""
        rows = np.flatnonzero(rows) if np.asarray(rows).dtype == bool else np.asarray(rows)
        arrays = ("status", "B_hat", "C", "CB", "Theta", "theta_bound", "CB_min_eig")
        return ISMBatch(
            **{k: getattr(self, k)[rows] for k in arrays},
            messages=[self.messages[int(r)] for r in rows],
            res_Q=self.res_Q[rows],
            res_B=self.res_B[rows],
            check_B=self.check_B,
            deferred=self.deferred,
        )


def joint_B(
    Delta: np.ndarray, Deltabar: np.ndarray, E: np.ndarray, Ebar: np.ndarray, U: np.ndarray
) -> np.ndarray:
    """Independent check of ``B_i``: least squares on both trajectories at once.

    ``[E, Ebar] = [A B] [[Delta, Deltabar], [U, 0]]`` holds for the true ``A, B`` (proof of
    Lemma 1), so its least-squares solution must agree with eq. ``lemma_B``; a disagreement
    exposes an estimate spoiled by an ill-conditioned ``bar Delta`` (stacked input).
    """
    m = U.shape[-2]
    Z = np.concatenate(
        [
            np.concatenate([Delta, Deltabar], axis=-1),
            np.concatenate([U, np.zeros_like(U)], axis=-1),
        ],
        axis=-2,
    )
    AB = np.concatenate([E, Ebar], axis=-1) @ np.linalg.pinv(Z, rcond=1e-15)
    return AB[..., -m:]


def _disagreement(B_hat: np.ndarray, Bj: np.ndarray) -> np.ndarray:
    return np.abs(B_hat - Bj).max(axis=(1, 2)) / np.maximum(np.abs(Bj).max(axis=(1, 2)), 1e-300)


def b_disagreement(
    Delta: np.ndarray,
    Deltabar: np.ndarray,
    E: np.ndarray,
    Ebar: np.ndarray,
    U: np.ndarray,
    B_hat: np.ndarray,
) -> np.ndarray:
    """Relative max-abs disagreement of ``B_hat`` with :func:`joint_B` per subsystem: (S,).

    The ``res_B`` of :func:`design_ism_batch` (checked by ``design.verify`` against ``b_tol``).
    """
    if B_hat.shape[0] == 0:
        return np.zeros(0)
    with np.errstate(all="ignore"):
        return _disagreement(B_hat, joint_B(Delta, Deltabar, E, Ebar, U))


def design_ism_batch(
    Delta: np.ndarray,
    Deltabar: np.ndarray,
    E: np.ndarray,
    Ebar: np.ndarray,
    U: np.ndarray,
    gamma_bound: np.ndarray,
    settings: ISMSettings,
    pinv_bar: np.ndarray | None = None,
    defer_check: bool = False,
) -> ISMBatch:
    """Lemma 3 for a stack: ``B_i`` estimate, ``C_i`` with ``C_i B_i > 0``, ``Theta_i``.

    ``pinv_bar`` (S, T, z): the pseudo-inverse of ``Deltabar`` if already at hand
    (:func:`estimate_B`). ``defer_check`` (with ``b_estimator=lemma``): leave ``res_B`` NaN;
    the caller computes it (:func:`b_disagreement`) for the rows it keeps (the precision
    prescreen drops rows before the check matters).
    """
    S, n = E.shape[:2]
    m = U.shape[1]
    status = np.full(S, int(Status.CERTIFIED), np.int8)
    msgs = [""] * S
    if S == 0:
        e = np.zeros(0)
        return ISMBatch(
            status,
            msgs,
            np.zeros((0, n, m)),
            np.zeros((0, m, n)),
            np.zeros((0, m, m)),
            e,
            e.copy(),
            e.copy(),
            e.copy(),
            e.copy(),
            check_B=settings.b_estimator == "lemma",
        )
    with np.errstate(all="ignore"):
        try:
            B_hat, res_Q = estimate_B(Delta, Deltabar, E, Ebar, U, pinv_bar)
            C = choose_C(B_hat, settings)
        except np.linalg.LinAlgError as exc:
            nan = np.full(S, np.nan)
            return ISMBatch(
                np.full(S, int(Status.ISM_FAILED), np.int8),
                [f"B estimate failed: {exc}"] * S,
                np.full((S, n, m), np.nan),
                np.full((S, m, n), np.nan),
                np.full((S, m, m), np.nan),
                nan,
                nan.copy(),
                nan.copy(),
                nan.copy(),
                nan.copy(),
            )
        deferred = defer_check and settings.b_estimator == "lemma"
        if deferred:
            res_B = np.full(S, np.nan)
        else:
            Bj = joint_B(Delta, Deltabar, E, Ebar, U)
            res_B = _disagreement(B_hat, Bj)
        if settings.b_estimator == "joint":
            B_hat = Bj
            C = choose_C(B_hat, settings)
        CB = C @ B_hat
        finite = np.isfinite(CB).reshape(S, -1).all(axis=1)
        sym = 0.5 * (CB + np.swapaxes(CB, 1, 2))
        lam_min = np.full(S, np.nan)
        norm = np.full(S, np.nan)
        if finite.any():
            lam_min[finite] = np.linalg.eigvalsh(sym[finite])[:, 0]
            norm[finite] = np.linalg.norm(CB[finite], ord=2, axis=(1, 2))
        bad = ~(lam_min > 0)
        bound = np.where(bad, np.nan, np.asarray(gamma_bound, float) * norm / lam_min)
    for r in np.flatnonzero(bad):
        status[r] = int(Status.ISM_FAILED)
        msgs[r] = f"lambda_min(sym(C_i B_i))={lam_min[r]:.3g} <= 0; {HINTS[Status.ISM_FAILED]}"
    # eq. Theta; with no perturbation (Gamma_i = 0) Lemma 3 only needs Theta_i > 0: we take
    # ||C B|| / lambda_min(sym C B), eq. Theta's gain for a unit bound, so that the sampled
    # loop's band h |C B| Theta_i stays far above the rounding of sigma = C x + zeta
    gb = np.asarray(gamma_bound, float)
    with np.errstate(all="ignore"):
        ratio = norm / lam_min
    theta = np.where(gb > 0, (1.0 + settings.theta_margin) * bound, ratio)
    return ISMBatch(
        status,
        msgs,
        B_hat,
        C,
        CB,
        theta,
        bound,
        lam_min,
        res_Q,
        res_B,
        check_B=settings.b_estimator == "lemma",
        deferred=deferred,
    )


def design_ism(
    Delta: np.ndarray,
    Deltabar: np.ndarray,
    E: np.ndarray,
    Ebar: np.ndarray,
    U: np.ndarray,
    gamma_bound: float,
    settings: ISMSettings,
) -> ISMDesign:
    """Lemma 3 for one subsystem: ``B_i`` estimate, ``C_i``, ``Theta_i`` (eq. ``Theta``)."""
    b = design_ism_batch(
        Delta[None],
        Deltabar[None],
        E[None],
        Ebar[None],
        U[None],
        np.array([gamma_bound]),
        settings,
    )
    return ISMDesign(
        Status(int(b.status[0])),
        b.messages[0],
        b.B_hat[0],
        b.C[0],
        b.CB[0],
        float(b.Theta[0]),
        float(b.theta_bound[0]),
        float(b.CB_min_eig[0]),
        float(b.res_Q[0]),
    )


def region_samples(n: int, region: float, points: int = 200) -> np.ndarray:
    """A deterministic grid on the box ``[-region, region]^n`` (corners included).

    ``k = max(2, floor(points ** (1/n)))`` points per axis, capped at ``4096`` points in all
    (corners first when the cap applies).
    """
    k = max(2, int(np.floor(points ** (1.0 / n) + 1e-9)))
    if k**n > 4096:
        k = 2
    axes = [np.linspace(-region, region, k)] * n
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, n)
    return grid[:4096]


def ism_margin_batch(CB: np.ndarray, Theta: np.ndarray, gamma_bound: np.ndarray) -> np.ndarray:
    """``eta_i = Theta_i lambda_min(sym C_i B_i) - Gamma_i ||C_i B_i||`` (proof of Lemma 3)."""
    lam = np.linalg.eigvalsh(0.5 * (CB + np.swapaxes(CB, 1, 2)))[:, 0]
    return Theta * lam - gamma_bound * np.linalg.norm(CB, 2, axis=(1, 2))


#: _region_features by (id(dictionary), n, region, boundary): (dictionary, features)
_FEATURES: dict[tuple, tuple] = {}


def _region_features(dictionary, n: int, region: float, boundary: bool = False) -> np.ndarray:
    """``Z(x)`` on :func:`region_samples` of the box, transposed: shape (z, P), read-only.

    ``boundary``: only the samples on the box's faces (some ``|x_j| = region``). Computed once
    per dictionary object and box (every shard and round of a run screens the same box).
    """
    key = (id(dictionary), int(n), float(region), bool(boundary))
    hit = _FEATURES.get(key)
    if hit is not None and hit[0] is dictionary:
        return hit[1]
    X = region_samples(n, region)
    if boundary:
        X = X[np.any(np.abs(X) >= region, axis=1)]
    with np.errstate(all="ignore"):
        Z = np.ascontiguousarray(np.asarray(dictionary.transform(X), float).T)
    Z.setflags(write=False)
    if len(_FEATURES) > 64:
        _FEATURES.clear()
    _FEATURES[key] = (dictionary, Z)
    return Z


def _rounding_term(
    ZsT: np.ndarray, E: np.ndarray, G: np.ndarray, C: np.ndarray, noise: np.ndarray | None
) -> np.ndarray:
    """``eps sqrt(sum_k ((|C_i| err)_k (G Z(x))_k)^2)`` per output row and sample: (S, m, P).

    ``err`` is the per-entry error of ``E``: ``eps |E|`` (the data's rounding), at least
    ``noise`` where given. Batched matrix products (not ``einsum``) over blocks of subsystems.
    """
    eps = float(np.finfo(E.dtype).eps)
    err = eps * np.abs(np.asarray(E, float))
    if noise is not None:
        err = np.maximum(err, np.asarray(noise, float)[:, None, None])
    CE2 = np.square(np.abs(C) @ err)  # (S, m, T)
    G = np.asarray(G, float)
    out = np.empty((G.shape[0], CE2.shape[1], ZsT.shape[1]))
    for i in range(0, G.shape[0], _CHUNK):  # blocks that stay in cache (3x faster than one)
        GZ = G[i : i + _CHUNK] @ ZsT  # (chunk, T, P)
        np.square(GZ, out=GZ)
        np.matmul(CE2[i : i + _CHUNK], GZ, out=out[i : i + _CHUNK])
    return np.sqrt(out, out=out)


#: subsystems per block in :func:`_rounding_term`
_CHUNK = 128


def sliding_mismatch_bound(
    dictionary,
    Delta: np.ndarray,
    E: np.ndarray,
    G: np.ndarray,
    F: np.ndarray,
    K: np.ndarray,
    B_hat: np.ndarray,
    C: np.ndarray,
    region: float,
    noise: np.ndarray | None = None,
) -> np.ndarray:
    """Predicted worst sliding-variable mismatch over ``|x| <= region``, from data only.

    Lemma 3 needs ``sigma_i' = C_i B_i (u^ISM + gamma_i)``: the data-based closed loop
    ``F_i Z(x) = E G Z(x)`` of eq. ``transient_new`` must equal the true one. With the data's
    rounding ``E_true - E`` and the equality residual ``R = I - Delta G`` the difference is

        ``delta_i(x) = C_i [(E_true - E) G + A_i R] Z(x)``.

    The designer does not know ``E_true`` or ``A_i``, but it knows the data's precision
    ``eps`` (``np.finfo(E.dtype).eps``), ``|E|``, ``G``, ``R`` and ``A_i ~ F_i - B_i K_i``. This
    returns, maximised over :func:`region_samples`,

        ``eps sqrt(sum_k ((|C_i| |E|)_k (G Z(x))_k)^2) + |C_i (F_i - B_i K_i) R Z(x)|``,

    a root-sum-square estimate (rounding errors of different samples are independent). Measured
    against the true mismatch on the paper's ring (300 subsystems, 5e5 box): median ratio 0.34,
    95 % below 1.2, all below 4.3; hence the default ``ism.region_safety = 5``.

    With measured (noisy) data the per-entry error of ``E`` is the noise rather than the
    rounding: ``noise`` (S,) is its estimated standard deviation (from the residual of the
    data equations, :func:`noise_level`), and each entry's error is taken as
    ``max(eps |E_jk|, noise_i)``.

    Returns
    -------
    ndarray, shape (S,)
        ``inf`` where ``Z`` overflows on the box.
    """
    S, n, T = E.shape
    if S == 0:
        return np.zeros(0)
    ZsT = _region_features(dictionary, n, region)  # (z, P)
    with np.errstate(all="ignore"):
        t1 = _rounding_term(ZsT, E, G, C, noise)  # (S, m, P)
        z = Delta.shape[1]
        R = np.asarray(np.eye(z) - Delta @ G, float)  # (S, z, z), in the data's precision
        CA = C @ (F - B_hat @ K)  # (S, m, z)
        t1 += np.abs((CA @ R) @ ZsT)
        pred = np.sqrt(np.square(t1).sum(axis=1)).max(axis=1)
    return np.where(np.isfinite(pred), pred, np.inf)


def rounding_mismatch_bound(
    dictionary,
    E: np.ndarray,
    G: np.ndarray,
    C: np.ndarray,
    region: float,
    noise: np.ndarray | None = None,
    *,
    boundary: bool = False,
) -> np.ndarray:
    """The rounding term of :func:`sliding_mismatch_bound` alone, for any ``G``: (S,).

    ``max_x |eps sqrt(sum_k ((|C_i| |E|)_k (G Z(x))_k)^2)|`` over :func:`region_samples` (with
    ``boundary``, over those on the box's faces only: a lower estimate of the same maximum,
    equal to it on the paper's tree, where ``Z`` grows outwards). Before
    the SDP the designer knows ``G_2`` (eqs. ``thm1``, ``thm2``: data only) and the
    minimum-norm part ``Delta^+ [I; 0]`` of ``G_1``; with that ``G`` this is the data's own
    prediction of the precision screen (Algorithm 1 then collects again at once instead of
    solving the SDP of data that cannot pass; see :func:`~ddism_lab.design.algorithm.design_dataset`).
    """
    S, n, T = E.shape
    if S == 0:
        return np.zeros(0)
    ZsT = _region_features(dictionary, n, region, boundary)
    with np.errstate(all="ignore"):
        t1 = _rounding_term(ZsT, E, G, C, noise)
        pred = np.sqrt(np.square(t1).sum(axis=1)).max(axis=1)
    return np.where(np.isfinite(pred), pred, np.inf)


def noise_level(
    res_data: np.ndarray, E: np.ndarray, z: int, m: int, floor: float = 1e-13
) -> np.ndarray:
    """Per-entry standard deviation of the data equations' error, from their residual.

    ``res_data`` is ``||E - proj(E)||_F / ||E||_F`` with ``proj`` the projection on the row space
    of ``[Delta; U]`` (Lemma 1): for errors of standard deviation ``s`` on ``E - A Delta - B U``
    the residual has ``n (T - z - m)`` degrees of freedom, so
    ``s ~ res_data ||E||_F / sqrt(n (T - z - m))``. Zero where ``T <= z + m`` (no redundancy)
    and where ``res_data <= floor``: the residual is computed in float64, so below ~1e-13 it is
    float64 rounding, not noise (extended-precision data are more accurate than that, and their
    rounding is the ``eps |E|`` term of :func:`sliding_mismatch_bound`).
    """
    S, n, T = E.shape
    dof = n * (T - z - m)
    if dof <= 0:
        return np.zeros(S)
    res = np.nan_to_num(np.asarray(res_data, float))
    normE = np.sqrt(np.einsum("snt,snt->s", np.asarray(E, float), np.asarray(E, float)))
    return np.where(res > floor, res * normE / np.sqrt(dof), 0.0)


def data_gains(Delta: np.ndarray, E: np.ndarray, n: int, svd=None) -> np.ndarray:
    """``G = [Delta^+ [I; 0], G_2]`` from one SVD of ``Delta``: the data-only part of ``G_i``.

    ``G_2 = Delta^+ [0; I] + N Gamma`` with ``N`` the null space of ``Delta`` and the
    minimum-norm ``Gamma = -(E N)^+ E Delta^+ [0; I]`` (eqs. ``thm1``, ``thm2``: ``Delta G_2 =
    [0; I]``, ``E G_2 = 0`` in least squares), the solution ``design.iss.solve_g2`` computes;
    ``G_1 = Delta^+ [I; 0]`` is the minimum-norm part of ``G_1 = Y P`` (eq. ``thm3``), whose
    null-space part the SDP chooses. ``Delta`` (S, z, T) of full row rank, ``E`` (S, n, T);
    ``svd``: ``np.linalg.svd(Delta)`` if already at hand.
    """
    S, z, T = Delta.shape
    Uz, sv, Vt = np.linalg.svd(Delta) if svd is None else svd
    Dp = np.swapaxes(Vt[:, :z], 1, 2) @ np.swapaxes(Uz / sv[:, None, :], 1, 2)  # (S, T, z)
    N = np.swapaxes(Vt[:, z:], 1, 2)  # (S, T, T - z)
    G = Dp.copy()
    if T > z:
        Gam = -np.linalg.pinv(E @ N, rcond=1e-12) @ (E @ Dp[:, :, n:])
        G[:, :, n:] += N @ Gam
    return G


def precision_prescreen(
    dictionary,
    Delta: np.ndarray,
    E: np.ndarray,
    res_data: np.ndarray,
    ism: ISMBatch,
    gamma_bound: np.ndarray,
    settings: ISMSettings,
    delta_svd=None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The precision screen predicted from the data alone, before the SDP (``ism.prescreen``).

    ``G_2`` and the minimum-norm part of ``G_1`` need no SDP (:func:`data_gains`); with them
    the rounding term of :func:`sliding_mismatch_bound` (:func:`rounding_mismatch_bound`, on
    the faces of the box: a lower estimate of its maximum over the grid) is held against the
    same limit ``eta_i / ism.region_safety`` as after the SDP (Lemma 1's ``B_i``, ``C_i``,
    ``Theta_i`` need the data only). The subsystems it rejects cannot pass the screen with
    these data; the rest are screened again with the returned numbers. On the paper's tree
    (1024 subsystems, T = 10) the prediction is within 3 % of the full screen's and rejects
    the same 280 subsystems.

    Parameters
    ----------
    Delta : ndarray, shape (S, z, T)
        Float64 ``Delta_i`` (full row rank: the data checks passed).
    E : ndarray, shape (S, n, T)
        ``X^+ - D W`` in the data's precision (its ``eps`` is the rounding).
    res_data : ndarray, shape (S,)
        Residual of the data equations (:func:`noise_level`).
    ism : ISMBatch
        Lemma 3 for the same rows (:func:`design_ism_batch`).
    gamma_bound : ndarray, shape (S,)
    settings : ISMSettings
    delta_svd : tuple of ndarray, optional
        ``np.linalg.svd(Delta)`` if already at hand (:func:`data_gains`).

    Returns
    -------
    pred, eta, limit : ndarray, shape (S,)
        The predicted mismatch, Lemma 3's margin and ``eta / region_safety``.
    reject : ndarray of bool, shape (S,)
        Where the prediction already exceeds the limit (ISM designs that failed are left to
        the later checks).
    """
    S, n = E.shape[:2]
    m = ism.C.shape[1]
    nan = np.full(S, np.nan)
    with np.errstate(all="ignore"):
        try:
            G = data_gains(Delta, np.asarray(E, float), n, delta_svd)
        except np.linalg.LinAlgError:
            return nan, nan.copy(), nan.copy(), np.zeros(S, bool)
    noise = noise_level(res_data, E, dictionary.n_features, m)
    pred = rounding_mismatch_bound(dictionary, E, G, ism.C, settings.region, noise, boundary=True)
    with np.errstate(all="ignore"):
        eta = ism_margin_batch(ism.CB, ism.Theta, gamma_bound)
        limit = eta / settings.region_safety
        reject = (ism.status == int(Status.CERTIFIED)) & ~((pred <= limit) & np.isfinite(pred))
    return pred, eta, limit, reject
