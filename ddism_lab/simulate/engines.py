"""The engines behind one protocol: the fused numba kernel and the plain numpy reference.

Both advance a :class:`~ddism_lab.simulate.params.State` by a
:class:`~ddism_lab.simulate.params.Window` of steps and fill
:class:`~ddism_lab.simulate.params.Records`; the design rows and the
:class:`~ddism_lab.simulate.params.Schedule` are fixed when the engine is made. They implement
the same discrete-time algorithm (see the package docstring); the numpy engine is the
reference the kernel is tested against.
"""

from __future__ import annotations

import math
import time
from typing import Protocol

import numpy as np

from ddism_lab.simulate.cache import _load_kernel_module
from ddism_lab.simulate.codegen import _KernelSpec
from ddism_lab.simulate.context import _Context
from ddism_lab.simulate.params import DesignArrays, Records, Schedule, State, Window
from ddism_lab.simulate.rng import _uniform_np

__all__ = ["Engine", "make_engine"]


class Engine(Protocol):
    """What the loop needs of an engine."""

    compile_s: float

    def advance(self, st: State, rec: Records, window: Window) -> int:
        """Advance ``st`` over ``window``, fill ``rec``; return the number of recorded steps."""
        ...


def make_engine(
    engine: str,
    ctx: _Context,
    sp: _KernelSpec,
    design: DesignArrays,
    schedule: Schedule,
    *,
    integrator: str,
    threads: int,
) -> Engine:
    """The engine called ``engine`` (``"numba"`` or ``"numpy"``) for one run."""
    if engine == "numba":
        return _NumbaEngine(sp, design, schedule, integrator=integrator, threads=threads)
    return _NumpyEngine(ctx, design, schedule, integrator=integrator)


class _NumbaEngine:
    """The generated fused kernel (:mod:`~ddism_lab.simulate.codegen`), loaded from the cache."""

    def __init__(
        self,
        sp: _KernelSpec,
        design: DesignArrays,
        schedule: Schedule,
        *,
        integrator: str,
        threads: int,
    ) -> None:
        self.design, self.schedule = design, schedule
        module = _load_kernel_module(sp)
        name = "advance_euler" if integrator == "euler" else "advance_rk4"
        if threads > 1:
            import numba

            numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
            name += "_par"
        self.fn = getattr(module, name)
        self.compile_s = 0.0

    def warm_up(self, st: State, n_rep: int) -> None:
        """Compile (or load from the on-disk cache) before timing: a call with no steps."""
        t0 = time.perf_counter()
        n, m = st.X.shape[1], st.U.shape[1]
        self.advance(st, Records.empty(0, n_rep, n, m), Window(0, 0, 0))
        self.compile_s = time.perf_counter() - t0

    def advance(self, st: State, rec: Records, window: Window) -> int:
        return int(self.fn(*st, *self.design, *rec, *window, *self.schedule))


def _dot_seq(M: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``M[i] @ V[i]`` summed left to right over the last axis (the generated code's order,
    so that both engines round alike; e.g. ``sigma(0) = C x(0) + zeta(0)`` is exactly 0)."""
    out = M[:, :, 0] * V[:, None, 0]
    for k in range(1, M.shape[2]):
        out = out + M[:, :, k] * V[:, None, k]
    return out


class _NumpyEngine:
    """Plain vectorised reference: one numpy step at a time, same discrete-time algorithm."""

    def __init__(
        self, ctx: _Context, design: DesignArrays, schedule: Schedule, *, integrator: str
    ) -> None:
        self.ctx, self.rk4 = ctx, integrator == "rk4"
        self.schedule = schedule
        self.dictionary = ctx.network.dictionary
        self.rep_rows = np.flatnonzero(design.rep_slot >= 0)
        self.rep_slots = design.rep_slot[self.rep_rows]
        self.compile_s = 0.0

    def _gamma(self, st: State, X: np.ndarray, t: float) -> np.ndarray:
        p = self.schedule
        pk, ac, om, tstep = p.perturbation, p.amplitude, p.omega, p.t_step
        N, m = X.shape[0], self.ctx.m
        if pk == 1:
            return self.ctx.plant.gamma(X, t)
        if pk == 2:
            return ac * (math.sin(om * t) * st.CPH + math.cos(om * t) * st.SPH)
        if pk == 3:
            return st.G.copy()
        if pk == 4:
            return np.full((N, m), ac if t >= tstep else 0.0)
        return np.zeros((N, m))

    def _dw(self, Y: np.ndarray) -> np.ndarray:
        """``D_i w_i = pattern @ y_i``, nonzero terms added left to right."""
        c = self.ctx
        dw = np.zeros_like(Y)
        for a in range(c.n):
            terms = [c.pattern[a, b] * Y[:, b] for b in range(c.n) if c.pattern[a, b] != 0.0]
            if terms:
                acc = terms[0]
                for t in terms[1:]:
                    acc = acc + t
                dw[:, a] = acc
        return dw

    def _deriv(
        self,
        X: np.ndarray,
        DW: np.ndarray,
        u: np.ndarray,
        g: np.ndarray,
        fX: np.ndarray | None = None,
    ) -> np.ndarray:
        """``f(x) + B (u + gamma) + D w``, nonzero terms added left to right."""
        c = self.ctx
        d = c.plant.f(X) if fX is None else fX.copy()
        ug = u + g
        for a in range(c.n):
            for k in range(c.m):
                if c.B[a, k] != 0.0:
                    d[:, a] = d[:, a] + c.B[a, k] * ug[:, k]
            if np.any(c.pattern[a] != 0.0):
                d[:, a] = d[:, a] + DW[:, a]
        return d

    def _drift(self, fX: np.ndarray, DW: np.ndarray, us: np.ndarray) -> np.ndarray:
        """``f(x) + B u* + D w`` (the nominal drift of the sliding mismatch)."""
        return self._deriv(fX, DW, us, np.zeros_like(us), fX)

    def advance(self, st: State, rec: Records, window: Window) -> int:
        c, p = self.ctx, self.schedule
        step0, n_steps, recf = window
        k_final, ce, dec, ism, pk, hold = (
            p.k_final,
            p.control_every,
            p.decimate,
            p.ism,
            p.perturbation,
            p.hold,
        )
        first_sig, tail, dt, h, phi = p.first_sigma, p.tail, p.dt, p.h, p.phi
        N, m = c.N, c.m
        net = c.network.interconnection
        rep_rows, rep_slots = self.rep_rows, self.rep_slots
        r = 0
        X = st.X
        for s in range(n_steps + recf):
            k = step0 + s
            commit = s < n_steps
            t = k * dt
            is_ctrl = k % ce == 0
            is_rec = k % dec == 0 or k == k_final
            if not commit and not is_rec:
                break
            if pk == 3 and (k % hold == 0 or s == 0):
                q = k // hold
                u01 = _uniform_np(st.key[0], np.arange(N)[:, None], np.arange(m)[None, :], q)
                st.G[:] = p.amplitude * (2.0 * u01 - 1.0)
            DW = self._dw(net.apply(X))
            sig = np.zeros((N, m))
            if is_ctrl:
                Zf = self.dictionary.transform(X)
                u = _dot_seq(c.K, Zf)
                if ism:
                    us = u
                    zd = _dot_seq(c.CF, Zf) + _dot_seq(c.C, DW)  # eq. transient_new
                    sig = _dot_seq(c.C, X) + st.Zeta
                    u = u - self._ism_law(sig, phi)
                    if commit:
                        st.Zeta[:] = st.Zeta - h * zd
                        st.Zd[:], st.Us[:] = zd, us
                if commit:
                    st.U[:] = u
            else:
                u = st.U.copy()
                if ism:
                    lag = h - (k % ce) * dt  # zeta on the segment between two samples
                    sig = _dot_seq(c.C, X) + (st.Zeta + lag * st.Zd)
                    us, zd = st.Us, st.Zd
            g = self._gamma(st, X, t)
            fX = c.plant.f(X)
            if ism and commit:
                dl = _dot_seq(c.C, self._drift(fX, DW, us)) - zd
                st.acc[6] = max(st.acc[6], float((dl * dl).sum(axis=1).max()))
            d1 = self._deriv(X, DW, u, g, fX)
            # reductions of this step
            s2 = (sig * sig).sum(axis=1)
            ms = float(s2.max())
            su = float((u * u).sum())
            sx = float((X * X).sum())
            st.acc[1] = max(st.acc[1], ms)
            if k >= first_sig:
                st.acc[0] = max(st.acc[0], ms)
            if is_rec:
                st.acc[5] = max(st.acc[5], float((g * g).sum(axis=1).max()))
            if k >= tail:
                st.acc[3] += sx
                st.acc[4] += 1.0
            if is_rec:
                rec.step[r] = k
                rec.agg[r, 0] = float(np.einsum("ia,iab,ib->", X, c.P.reshape(N, c.n, c.n), X))
                rec.agg[r, 1] = math.sqrt(sx)
                rec.agg[r, 2] = float(np.abs(X).max())
                rec.agg[r, 3] = math.sqrt(ms)
                rec.agg[r, 4] = math.sqrt(su / N)
                rec.x[r, rep_slots] = X[rep_rows]
                rec.sigma[r, rep_slots] = sig[rep_rows]
                rec.u[r, rep_slots] = u[rep_rows]
                r += 1
            if not commit:
                break
            st.acc[2] += su
            if self.rk4:
                half = 0.5 * dt
                acc = d1.copy()
                XA = X + half * d1
                d2 = self._deriv(XA, self._dw(net.apply(XA)), u, self._gamma(st, XA, t + half))
                acc += 2.0 * d2
                XB = X + half * d2
                d3 = self._deriv(XB, self._dw(net.apply(XB)), u, self._gamma(st, XB, t + half))
                acc += 2.0 * d3
                XA = X + dt * d3
                d4 = self._deriv(XA, self._dw(net.apply(XA)), u, self._gamma(st, XA, t + dt))
                X[:] = X + (dt / 6.0) * (acc + d4)
            else:
                X[:] = X + dt * d1
        return r

    def _ism_law(self, sig: np.ndarray, phi: float) -> np.ndarray:
        """``Theta sigma / max(|sigma|, phi)`` (eq. ``ISM_U``; the sign of the scalar case)."""
        th = self.ctx.Theta[:, None]
        if sig.shape[1] == 1 and phi == 0.0:
            return th * np.sign(sig)
        den = np.sqrt((sig * sig).sum(axis=1)) if sig.shape[1] > 1 else np.abs(sig[:, 0])
        den = np.maximum(den, phi)[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(den > 0.0, th * (sig / np.where(den > 0.0, den, 1.0)), 0.0)
