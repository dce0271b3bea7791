"""The bounds the simulation is checked against: sliding band, CLF floor, ISM margin."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from ddism_lab.network import Network
from ddism_lab.plant import Plant
from ddism_lab.simulate.context import _design_arrays

log = logging.getLogger("ddism_lab")


def sigma_band(network: Network, block: Any, *, control_period: float) -> np.ndarray:
    """Nominal quasi-sliding band ``eps_i = h |C_i B_i| (Theta_i + Gamma_i)`` per subsystem.

    One held controller sample of length ``h`` changes ``sigma_i`` by ``h C_i B_i (u^ISM +
    gamma_i)`` with ``|u^ISM| = Theta_i`` (eq. ``ISM_U``) and ``|gamma_i| <= Gamma_i`` (eq.
    ``Gamma``), plus ``h delta_i`` with the sliding mismatch

        delta_i = C_i (f_i(x_i) + B_i u_i* + D_i w_i) - C_i (F_i Z_i(x_k) + D_i w_k),

    ``x_k`` the last sample: Lemma 1's residual of ``Delta G = I`` at ``x_k`` (zero in exact
    arithmetic, about ``1e-2`` at ``|x| = 5e5`` in double precision: the dictionary's
    ``x1**2 = 2.5e11`` multiplies the rounding of ``F_i``) plus the nominal drift's variation
    over the hold (zero for ``h = dt``). From ``sigma_k`` in ``(0, eps]`` (m = 1, ``C B > 0``)
    the next sample is ``sigma_k - h C B Theta + h (C B gamma + delta)``, which stays in
    ``[-eps, eps]`` for

        eps_i = h (|C_i B_i| (Theta_i + Gamma_i) + max_t |delta_i|)

    as long as ``|delta_i| <= eta_i`` (:func:`ism_margin`), with ``B_i`` the plant's input
    matrix. The designer only has the data-based estimate ``B^_i`` of eq. ``lemma_B``, and
    ``|C_i B_i v| <= (|C_i B^_i| + |C_i (B_i - B^_i)|) |v|``, so the band the sampled loop
    holds is

        eps_i = h (|C_i B^_i| (Theta_i + Gamma_i) + |C_i (B_i - B^_i)| (Theta_i + Gamma_i)
                   + max_t |delta_i|).

    The second term is the ISM input's own mismatch (:func:`ism_input_mismatch`): without
    perturbation (``Gamma_i = 0``) the unit-vector law chatters exactly at the edge
    ``h |C_i B_i| Theta_i`` of the true loop, so a ``B^_i`` off by 4e-8 relative shows as
    ``max |sigma|`` 4e-8 above ``h |C_i B^_i| Theta_i`` (seeds 1098 and 1160 of
    :func:`ddism_lab.generator.random_plant`, where ``|C x|, |zeta| <= 1.2`` make the
    rounding of ``sigma = C x + zeta`` about 1e-16, four orders smaller). This function
    returns the first term (computable from the design alone, as the recorders do); the
    simulator adds ``h`` times the second (metric ``sigma_band_input``) and ``h max |delta|``
    measured along the run (metrics ``sigma_band_nominal``, ``sliding_mismatch`` and
    ``sigma_band``, the sum).

    Returns
    -------
    ndarray, shape (N,)
    """
    arr = _design_arrays(network, block, "ism")
    return sigma_band_of(
        arr["C"], arr["B_hat"], arr["Theta"], network.plant.gamma_bound, control_period
    )


def sigma_band_of(
    C: np.ndarray, B_hat: np.ndarray, Theta: np.ndarray, gamma_bound: float, control_period: float
) -> np.ndarray:
    """:func:`sigma_band` from the design's arrays: ``h |C_i B_i| (Theta_i + Gamma_i)``.

    ``C`` (N, m, n), ``B_hat`` (N, n, m), ``Theta`` (N,); used by the recorders, which hold the
    design table but not the network.

    Examples
    --------
    >>> eps = sigma_band_of(np.ones((1, 1, 2)), np.full((1, 2, 1), 0.5), np.array([20.1]), 20.0, 1e-4)
    >>> round(float(eps[0]), 6)
    0.00401
    """
    CB = np.einsum("imn,ink->imk", np.asarray(C, float), np.asarray(B_hat, float))
    norm = np.linalg.norm(CB, 2, axis=(1, 2))
    return control_period * norm * (np.asarray(Theta, float) + gamma_bound)


def ism_input_mismatch(network: Network, block: Any) -> np.ndarray:
    """``(Theta_i + Gamma_i) |C_i (B_i - B^_i)|`` per subsystem: the ISM input's mismatch.

    One held sample of ``u^ISM + gamma_i`` (norm at most ``Theta_i + Gamma_i``) moves
    ``sigma_i`` by ``h C_i B_i (u^ISM + gamma_i)`` through the plant's ``B_i``, while the
    nominal band :func:`sigma_band` is computed with the data-based ``B^_i`` (eq.
    ``lemma_B``); this is the difference's bound (see :func:`sigma_band`). Uses the true
    plant: a diagnostic of the simulation, unavailable to the designer.

    Returns
    -------
    ndarray, shape (N,)
    """
    arr = _design_arrays(network, block, "ism")
    B = np.asarray(Plant(network.plant).B, float)
    CdB = np.einsum("imn,ink->imk", arr["C"], B[None] - arr["B_hat"])
    norm = np.linalg.norm(CdB, 2, axis=(1, 2))
    return norm * (arr["Theta"] + float(network.plant.gamma_bound))


def _l1_gain(A: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Upper bound of ``int_0^inf |e^{A s} M|_F ds`` per subsystem (inf if not Hurwitz).

    With ``A = V diag(lambda) V^-1`` and ``W = V^-1 M``, ``|e^{A s} M| <= sum_k |v_k| |w_k|
    e^{Re(lambda_k) s}``, so the integral is at most ``sum_k |v_k| |w_k| / -Re(lambda_k)``
    (within a few tens of percent of the exact value for the paper's well-damped loops).
    Where the eigenbasis is ill-conditioned (near-defective ``A``) the integral is evaluated
    by propagating the matrix exponential on a grid instead.
    """
    from scipy.linalg import expm

    N = A.shape[0]
    gains = np.full(N, np.inf)
    finite = np.isfinite(A).reshape(N, -1).all(axis=1) & np.isfinite(M).reshape(N, -1).all(axis=1)
    lam = np.full((N, A.shape[1]), np.nan, complex)
    V = np.full(A.shape, np.nan, complex)
    if finite.any():
        lam[finite], V[finite] = np.linalg.eig(A[finite])
    with np.errstate(invalid="ignore"):
        good = finite & (lam.real.max(axis=1) < 0)
    cond = np.full(N, np.inf)
    if good.any():
        cond[good] = np.linalg.cond(V[good])
    modal = np.flatnonzero(good & (cond < 1e6))
    if modal.size:
        W = np.linalg.solve(V[modal], M[modal].astype(complex))  # (b, n, m)
        vn = np.linalg.norm(V[modal], axis=1)  # |v_k|, (b, n)
        wn = np.linalg.norm(W, axis=2)  # |w_k|, (b, n)
        gains[modal] = np.sum(vn * wn / -lam[modal].real, axis=1)
    for i in np.flatnonzero(good & (cond >= 1e6)):
        slow, fast = float(-lam[i].real.max()), float(np.abs(lam[i]).max())
        horizon = 40.0 / slow
        steps = int(min(200000, max(400, np.ceil(horizon * fast * 20))))
        ds = horizon / steps
        Phi = expm(A[i] * ds)
        Mk = M[i].copy()
        total = 0.5 * float(np.linalg.norm(Mk))
        for _ in range(steps):
            Mk = Phi @ Mk
            total += float(np.linalg.norm(Mk))
        gains[i] = (total - 0.5 * float(np.linalg.norm(Mk))) * ds
    return gains


def clf_floor(
    network: Network,
    block: Any,
    *,
    controller: str,
    control_period: float,
    factor: float = 2.0,
) -> float:
    """The floor ``V_floor`` of the CLF test (see the module docstring).

    ``V_floor = factor * sum_i lambda_max(P_i) r_i^2`` with the ultimate bound ``r_i`` of
    ``|x_i|``: with the ISM ``r_i = (|E_i| + g_i) eps_i`` (``eps_i`` from :func:`sigma_band`,
    ``E_i = B_i (C_i B_i)^-1``, ``g_i`` the L1 gain of ``e^{A_i s} A_i E_i``); without it
    ``r_i = Gamma_i int |e^{A_i s} B_i| ds``. ``A_i = F_i[:, :n]`` is the data-based closed
    loop at the origin (eq. ``lemma_closed``). Returns ``inf`` when an ``A_i`` is not Hurwitz.
    With the ISM the floor scales like ``(h (Theta + Gamma))^2``: halving the sampling period
    quarters it.
    """
    arr = _design_arrays(network, block, "ism" if controller == "ism" else "iss_only")
    n = network.n_states
    A = arr["F"][:, :, :n]
    if not np.isfinite(A).all():
        return float("inf")
    B = arr["B_hat"]
    lam_P = np.linalg.eigvalsh(arr["P"])[:, -1]
    gamma = float(network.plant.gamma_bound)
    if controller == "ism":
        CB = np.einsum("imn,ink->imk", arr["C"], B)
        E = B @ np.linalg.inv(CB)
        eps = sigma_band(network, block, control_period=control_period)
        g = _l1_gain(A, A @ E)
        r = (np.linalg.norm(E, 2, axis=(1, 2)) + g) * eps
    else:
        if not np.isfinite(B).all():
            return float("inf")
        r = gamma * _l1_gain(A, B)
    return float(factor * np.sum(lam_P * r**2))


def transient_mismatch(network: Network, block: Any, X: np.ndarray) -> np.ndarray:
    """``|C_i (f_i(x_i) + B_i K_i Z_i(x_i) - F_i Z_i(x_i))|`` per subsystem at states ``X``.

    The sliding-variable dynamics are ``sigma_i' = C_i B_i (u^ISM + gamma_i) + delta_i`` with
    this ``delta_i``: zero when the data-based closed loop of eq. ``lemma_closed`` equals the true
    closed loop (Lemma 1's ``I = Delta G`` exactly). Lemma 3's reachability argument holds
    while ``|delta_i|`` stays below the margin ``eta_i`` (:func:`ism_margin`); residuals of
    ``Delta G = I`` are multiplied by ``Z(x)`` (e.g. ``x1**2 = 2.5e11`` at ``|x| = 5e5``).
    Uses the true plant: a diagnostic of the simulation, unavailable to the designer.

    Returns
    -------
    ndarray, shape (N,)
    """
    arr = _design_arrays(network, block, "ism")
    X = np.asarray(X, float)
    plant = Plant(network.plant)
    Z = network.dictionary.transform(X)
    u = np.einsum("imz,iz->im", arr["K"], Z)
    true = plant.f(X) + u @ plant.B.T
    d = np.einsum("imn,in->im", arr["C"], true - np.einsum("inz,iz->in", arr["F"], Z))
    return np.linalg.norm(d, axis=1)


def ism_margin(network: Network, block: Any) -> np.ndarray:
    """``eta_i = Theta_i lambda_min(sym C_i B_i) - Gamma_i |C_i B_i|`` (proof of Lemma 3).

    With ``B_i`` the data-based estimate of eq. ``lemma_B``; 0.1 for the paper's numbers.
    """
    from ddism_lab.design.ism import ism_margin_batch

    arr = _design_arrays(network, block, "ism")
    CB = np.einsum("imn,ink->imk", arr["C"], arr["B_hat"])
    return ism_margin_batch(CB, arr["Theta"], np.full(len(CB), network.plant.gamma_bound))


def step_amplification(
    network: Network, block: Any, *, dt: float, control_period: float, integrator: str
) -> np.ndarray:
    """``max_k |R(s lambda_k(A_i))|`` per subsystem: < 1 when the step suits the closed loop.

    ``A_i = F_i[:, :n]`` is the data-based closed loop at the origin (eq. ``lemma_closed``).
    The sampled controller with period ``h`` acts like a forward-Euler step of it
    (``R(z) = 1 + z`` at ``s = h``) and the integrator adds its own amplification at
    ``s = dt`` (Euler's ``1 + z`` or RK4's ``1 + z + z^2/2 + z^3/6 + z^4/24``); the larger of
    the two is returned. A value ``>= 1`` means the discrete loop is unstable for that
    subsystem (its fastest mode is too fast for the step): the scenario is ``stiff``.

    Returns
    -------
    ndarray, shape (N,)
        ``inf`` where ``A_i`` is not finite.
    """
    arr = _design_arrays(network, block, "iss_only")
    n = network.n_states
    A = arr["F"][:, :, :n]
    out = np.full(A.shape[0], np.inf)
    ok = np.isfinite(A).reshape(A.shape[0], -1).all(axis=1)
    if not ok.any():
        return out
    lam = np.linalg.eigvals(A[ok])

    def rk4(z: np.ndarray) -> np.ndarray:
        return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24

    sampled = np.abs(1 + control_period * lam).max(axis=1)
    step = np.abs((rk4 if integrator == "rk4" else (lambda z: 1 + z))(dt * lam)).max(axis=1)
    out[ok] = np.maximum(sampled, step)
    return out
