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
one conic solve per shard. ``sigma`` is

* ``data.tv_noise`` when given (a known sensor noise level), else
* estimated from the data: the median absolute deviation of the second differences of the
  samples of both trajectories of the same state component, ``sigma = MAD / 0.6745 / sqrt(6)``
  (robust to the sparse kinks a held input puts in ``x``). This is an *upper* estimate: the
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

All series of a shard (subsystems x states x trajectories) go to the solver as one problem
(cvxpy + Clarabel, the project's solver stack): one canonicalisation and one interior-point solve
per shard instead of thousands of tiny ones (``experiments/noise_sweep.py`` reports the time).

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

__all__ = ["TVError", "estimate_noise", "tv_derivative", "tv_denoise"]

#: MAD -> standard deviation for Gaussian noise
_MAD_SCALE = 0.6744897501960817


class TVError(RuntimeError):
    """The TV solver did not return an accurate solution."""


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
    chunk: int = 512,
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
    chunk : int
        Series per conic problem (bounds the solver's memory; the solution does not depend on
        it: the series are independent).

    Returns
    -------
    ndarray, shape (M, K)
        ``x_hat``; series with ``sigma = 0`` (discrepancy form) are returned unchanged, series
        with a NaN or inf sample are returned as NaN.

    Raises
    ------
    TVError
        When Clarabel does not reach an optimal solution.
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
    for c0 in range(0, rows.size, chunk):
        r = rows[c0 : c0 + chunk]
        lam = None if weight is None else np.full(r.size, float(weight))
        out[r] = _solve_chunk(Y[r], tau, None if weight is not None else sigma[r], lam, solver_tol)
    return out


def _solve_chunk(
    Ys: np.ndarray, tau: float, sigma: np.ndarray | None, weight: np.ndarray | None, tol: float
) -> np.ndarray:
    """One conic problem for a chunk of series (discrepancy form if ``sigma`` is given)."""
    import cvxpy as cp

    K = Ys.shape[1]
    # scale each series to O(1) so one set of solver tolerances fits all of them
    mean = Ys.mean(axis=1, keepdims=True)
    scale = np.maximum(np.abs(Ys - mean).max(axis=1), 1e-300)
    Yn = (Ys - mean) / scale[:, None]
    R = Ys.shape[0]
    D2 = _second_difference(K)
    X = cp.Variable((K, R))  # one column per series: D2 @ X is one sparse product
    tv = cp.abs(D2 @ X)
    if weight is not None:
        lam_n = (weight / tau) / scale  # the weight form in the normalised series
        obj = cp.sum(tv @ lam_n) + 0.5 * cp.sum_squares(X - Yn.T)
        prob = cp.Problem(cp.Minimize(obj))
    else:
        delta = math.sqrt(K) * sigma / scale
        prob = cp.Problem(cp.Minimize(cp.sum(tv)), [cp.norm(X - Yn.T, 2, axis=0) <= delta])
    try:
        prob.solve(solver=cp.CLARABEL, tol_feas=tol, tol_gap_abs=tol, tol_gap_rel=tol)
    except cp.error.SolverError as exc:  # pragma: no cover - solver failure
        raise TVError(f"data.derivative=tv: Clarabel failed ({exc})") from None
    if prob.status != cp.OPTIMAL or X.value is None:
        raise TVError(
            f"data.derivative=tv: Clarabel returned {prob.status!r}; try data.tv_weight=<lambda> "
            "or another data.derivative"
        )
    return X.value.T * scale[:, None] + mean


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
