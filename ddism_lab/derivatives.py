"""Total-variation regularised differentiation of sampled states (Remark 2, ``data.derivative=tv``).

Remark 2 of the paper estimates the derivative samples ``X_i^+`` (eq. ``Sip``) from the sampled
states by numerical differentiation and suggests total-variation regularisation (Rudin, Osher and
Fatemi, 1992) against noise. Following Chartrand (2011, "Numerical differentiation of noisy,
nonsmooth data"), the derivative ``v`` of a sampled signal ``y_k = x(t_k) + e_k`` is the minimiser
of ``lambda TV(v) + 1/2 |A v - y|^2`` with ``A`` the antiderivative. On the sample grid, with one
derivative value per sampling interval (``v_k`` on ``[t_k, t_k+1)``, the interval over which the
data's input is held) and the integration constant free, ``x_hat = c + tau cumsum(v)`` and
``TV(v) = sum_k |x_hat_k+2 - 2 x_hat_k+1 + x_hat_k| / tau``, so the problem is exactly the convex
second-order (``l1`` trend-filtering) denoising problem

    min_x  sum_k |(D2 x)_k|   subject to   |y - x|_2 <= delta          (discrepancy form)
    min_x  lambda / tau sum_k |(D2 x)_k| + 1/2 |y - x|_2^2              (weight form)

and ``v_k = (x_hat_k+1 - x_hat_k) / tau`` -- a forward difference of the denoised states, so a
noise-free record (``delta = 0``) gives back the forward differences exactly.

The weight is chosen from the data by Morozov's discrepancy principle: the fit may deviate from
the samples by no more than the noise, ``delta^2 = K sigma^2`` over ``K`` samples. Its
Lagrange multiplier is the ``lambda`` of the weight form, so no search over ``lambda`` is needed:
one conic solve per series. ``sigma`` is

* ``data.tv_noise`` when given (a known sensor noise level), else
* estimated from the data: the median absolute deviation of the second differences of the
  series' samples, ``sigma = MAD / 0.6745 / sqrt(6)`` (robust to the sparse kinks a held input
  puts in ``x``; :func:`estimate_noise` can pool series that share a sensor). This is an *upper* estimate: the
  second differences also hold the signal's own curvature ``tau^2 x''`` and, where the input
  switches at every sample, its jumps ``tau B (u_k+1 - u_k)``, so with such data and little noise
  the estimate is set by the signal and the principle over-smooths -- give ``data.tv_noise``, or
  excite with a held input (``data.excitation=prbs data.prbs_hold>=4``) so that the derivative is
  piecewise smooth on the sample scale, which is TV's prior.

TV's prior is a piecewise-constant derivative. Where the derivative is smooth on the sample
scale the minimiser staircases it; at low noise forward differences are then more accurate and the
gain of TV appears once the noise dominates that bias (``tests/test_derivatives.py`` measures
both cases).

``data.tv_weight = lambda`` fixes the weight of the weight form instead (units of the state times
seconds: the ``lambda`` of Chartrand's functional for the derivative).

Every series (subsystem x state x trajectory) is one small conic problem given straight to
Clarabel, the project's conic solver, with its matrices built once per record length: about
1-2 ms per series of 42 samples and 14-22 ms for 401 on this machine (batching a shard into one
cvxpy problem was 3-4x slower), and each series' result is independent of the shard it is in.

Examples
--------
>>> import numpy as np
>>> t = np.arange(41) * 0.01
>>> y = np.abs(t - 0.2)[None, :]                  # derivative -1 then +1
>>> v = tv_derivative(y, 0.01, noise=0.0)        # noise-free: forward differences
>>> bool(np.allclose(v[0, :-1], np.diff(y[0]) / 0.01))
True
>>> rng = np.random.default_rng(0)
>>> yn = y + 1e-3 * rng.standard_normal(y.shape)
>>> e_tv = np.abs(tv_derivative(yn, 0.01, noise=1e-3)[0, :-1] - np.sign(t[:-1] - 0.2 + 0.005))
>>> e_fw = np.abs(np.diff(yn[0]) / 0.01 - np.sign(t[:-1] - 0.2 + 0.005))
>>> bool(np.median(e_tv) < np.median(e_fw))
True
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["estimate_noise", "tv_derivative", "tv_denoise"]

#: MAD -> standard deviation for Gaussian noise
_MAD_SCALE = 0.6744897501960817


def estimate_noise(Y: np.ndarray, *, pool_axis: int | None = None) -> np.ndarray:
    """Noise level of sampled series from the MAD of their second differences.

    Parameters
    ----------
    Y : ndarray, shape (..., K)
        Samples along the last axis (``K >= 3``).
    pool_axis : int, optional
        An axis whose series share one sensor (e.g. the two trajectories of a state component);
        their second differences are pooled and the estimate is broadcast back along it.

    Returns
    -------
    ndarray, shape ``Y.shape[:-1]``
        ``sigma = median |d2 - median d2| / 0.6745 / sqrt(6)`` (``d2 = y_k+1 - 2 y_k + y_k-1``
        has standard deviation ``sqrt(6) sigma`` for white noise).

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> s = estimate_noise(0.1 * rng.standard_normal((1, 4000)))
    >>> bool(abs(s[0] - 0.1) < 0.01)
    True
    """
    Y = np.asarray(Y, dtype=float)
    if Y.shape[-1] < 3:
        raise ValueError(f"estimate_noise needs >= 3 samples per series, got {Y.shape[-1]}")
    d2 = Y[..., 2:] - 2.0 * Y[..., 1:-1] + Y[..., :-2]
    if pool_axis is not None:
        ax = pool_axis % (Y.ndim - 1)
        d2 = np.moveaxis(d2, ax, -2)
        shp = d2.shape
        d2 = d2.reshape(*shp[:-2], 1, shp[-2] * shp[-1])
    med = np.median(d2, axis=-1, keepdims=True)
    mad = np.median(np.abs(d2 - med), axis=-1)
    sigma = mad / _MAD_SCALE / math.sqrt(6.0)
    if pool_axis is not None:
        sigma = np.broadcast_to(sigma, shp[:-1])
        sigma = np.moveaxis(sigma, -1, ax)
    return np.ascontiguousarray(sigma)


def _second_difference(K: int):
    import scipy.sparse as sp

    return sp.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(K - 2, K), format="csr")


def tv_denoise(
    Y: np.ndarray,
    tau: float,
    *,
    noise: np.ndarray | float | None = None,
    weight: float | None = None,
    solver_tol: float = 1e-9,
) -> np.ndarray:
    """Denoised states ``x_hat`` whose forward differences are the TV-regularised derivative.

    Parameters
    ----------
    Y : ndarray, shape (M, K)
        ``M`` sampled series of ``K >= 3`` samples each, sampling time ``tau``.
    tau : float
        Sampling time.
    noise : float or ndarray (M,), optional
        Noise standard deviation per series for the discrepancy form (``|y - x| <= sqrt(K)
        sigma``); None estimates it with :func:`estimate_noise`. Ignored with ``weight``.
    weight : float, optional
        ``lambda`` of the weight form (Chartrand's weight of ``TV(v)``); None: discrepancy form.
    solver_tol : float
        Clarabel's feasibility / gap tolerances.

    Returns
    -------
    ndarray, shape (M, K)
        ``x_hat``; series with ``sigma = 0`` (discrepancy form) are returned unchanged, series
        with a NaN or inf sample are returned as NaN.

    Notes
    -----
    A series Clarabel does not solve comes back as NaN (with a warning), like a series with
    a NaN sample.
    """
    Y = np.asarray(Y, dtype=float)
    if Y.ndim != 2 or Y.shape[1] < 3:
        raise ValueError(f"tv_denoise needs Y of shape (M, K>=3), got {Y.shape}")
    M, K = Y.shape
    out = Y.copy()
    bad = ~np.isfinite(Y).all(axis=1)  # e.g. an open loop that escaped: left NaN for the design
    out[bad] = np.nan
    if M == 0 or bad.all():
        return out
    if weight is not None:
        if not (np.isfinite(weight) and weight >= 0):
            raise ValueError(f"data.tv_weight must be a finite number >= 0, got {weight!r}")
        if weight == 0:
            return out
        rows = np.flatnonzero(~bad)
    else:
        if noise is None:
            sigma = np.zeros(M)
            sigma[~bad] = estimate_noise(Y[~bad])
        else:
            sigma = np.broadcast_to(np.asarray(noise, dtype=float), (M,))
        if not (np.isfinite(sigma[~bad]).all() and (sigma[~bad] >= 0).all()):
            raise ValueError("data.tv_noise must be finite and >= 0")
        rows = np.flatnonzero((sigma > 0) & ~bad)
        if rows.size == 0:
            return out
    K = Y.shape[1]
    data = _problem_data(K)
    for r in rows:
        lam = None if weight is None else float(weight)
        out[r] = _solve_series(Y[r], tau, None if weight is not None else sigma[r], lam, data,
                               solver_tol)  # fmt: skip
    return out


def _problem_data(K: int) -> dict:
    """Clarabel's matrices for series of ``K`` samples (``v = [x (K); t (K-2)]``, ``|D2 x| <= t``).

    Cones: ``t - D2 x >= 0``, ``t + D2 x >= 0`` (nonnegative), and for the discrepancy form
    ``(delta, x - y)`` in the second-order cone.
    """
    import scipy.sparse as sp

    D2 = _second_difference(K).tocsc()
    I2 = sp.identity(K - 2, format="csc")
    lin = sp.vstack([sp.hstack([D2, -I2]), sp.hstack([-D2, -I2])])
    soc = sp.vstack(
        [sp.csc_matrix((1, 2 * K - 2)), sp.hstack([-sp.identity(K), sp.csc_matrix((K, K - 2))])]
    )
    P_w = sp.block_diag([sp.identity(K), sp.csc_matrix((K - 2, K - 2))], format="csc")
    return {
        "K": K,
        "A_d": sp.vstack([lin, soc]).tocsc(),
        "A_w": lin.tocsc(),
        "P_d": sp.csc_matrix((2 * K - 2, 2 * K - 2)),
        "P_w": sp.triu(P_w).tocsc(),
    }


def _solve_series(
    y: np.ndarray,
    tau: float,
    sigma: float | None,
    weight: float | None,
    data: dict,
    tol: float,
) -> np.ndarray:
    """One series with Clarabel (discrepancy form if ``sigma`` is given, else the weight form).

    Each series is its own problem, so the result does not depend on which other series share
    the shard (bitwise reproducible whatever the shard size). A series Clarabel cannot solve to
    ``tol`` (nor to 1e-7 on a second try) comes back as NaN, with a warning: the design then
    reports that subsystem's data as invalid instead of failing the shard.
    """
    import warnings

    import clarabel

    K = data["K"]
    mean = y.mean()
    scale = max(float(np.abs(y - mean).max()), 1e-300)  # O(1) series: one set of tolerances
    yn = (y - mean) / scale
    nl = 2 * (K - 2)
    if weight is not None:
        lam_n = (weight / tau) / scale  # the weight form in the normalised series
        P, A = data["P_w"], data["A_w"]
        q = np.r_[-yn, np.full(K - 2, lam_n)]
        b = np.zeros(nl)
        cones = [clarabel.NonnegativeConeT(nl)]
    else:
        P, A = data["P_d"], data["A_d"]
        q = np.r_[np.zeros(K), np.ones(K - 2)]
        b = np.r_[np.zeros(nl), math.sqrt(K) * sigma / scale, -yn]
        cones = [clarabel.NonnegativeConeT(nl), clarabel.SecondOrderConeT(K + 1)]
    for t in (tol, 1e-7):
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.tol_feas = st.tol_gap_abs = st.tol_gap_rel = t
        sol = clarabel.DefaultSolver(P, q, A, b, cones, st).solve()
        if str(sol.status) == "Solved":
            return np.asarray(sol.x[:K]) * scale + mean
    warnings.warn(
        f"data.derivative=tv: Clarabel returned {sol.status} for a series; its derivative "
        "samples are left NaN (try data.tv_weight=<lambda> or another data.derivative)",
        stacklevel=3,
    )
    return np.full(K, np.nan)


def tv_derivative(
    Y: np.ndarray,
    tau: float,
    *,
    noise: np.ndarray | float | None = None,
    weight: float | None = None,
    pool_axis: int | None = None,
) -> np.ndarray:
    """TV-regularised derivative along the last axis; the last sample is invalid (NaN).

    Parameters
    ----------
    Y : ndarray, shape (..., K)
        Sampled series (``K >= 3``), sampling time ``tau``.
    tau : float
        Sampling time.
    noise : float or ndarray broadcastable to ``Y.shape[:-1]``, optional
        Noise standard deviation (discrepancy principle); None estimates it from the data
        (:func:`estimate_noise`, pooled along ``pool_axis``).
    weight : float, optional
        Fixed ``lambda`` instead of the discrepancy principle.
    pool_axis : int, optional
        See :func:`estimate_noise`.

    Returns
    -------
    ndarray, same shape as ``Y``
        ``v_k = (x_hat_k+1 - x_hat_k) / tau`` for ``k < K - 1``, NaN at ``k = K - 1``.
    """
    Y = np.asarray(Y, dtype=float)
    lead = Y.shape[:-1]
    K = Y.shape[-1]
    flat = Y.reshape(-1, K)
    sig = None
    if weight is None:
        if noise is None:
            with np.errstate(invalid="ignore"):
                sig = estimate_noise(Y, pool_axis=pool_axis).reshape(-1)
            sig = np.where(np.isfinite(sig), sig, 0.0)  # non-finite series stay NaN anyway
        else:
            sig = np.broadcast_to(np.asarray(noise, dtype=float), lead).reshape(-1)
    Xh = tv_denoise(flat, tau, noise=sig, weight=weight)
    out = np.full_like(flat, np.nan)
    out[:, :-1] = np.diff(Xh, axis=1) / tau
    return out.reshape(*lead, K)
