"""The engines behind one protocol: the fused numba kernel and the plain numpy reference.

Both advance a :class:`~ddism_lab.simulate.params.State` by a
:class:`~ddism_lab.simulate.params.Window` of steps and fill
:class:`~ddism_lab.simulate.params.Records`; the design rows and the
:class:`~ddism_lab.simulate.params.Schedule` are fixed when the engine is made. They implement
the same discrete-time algorithm (see the package docstring); the numpy engine is the
reference the kernel is tested against.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Protocol

import numpy as np

from ddism_lab.simulate.cache import _load_kernel_module
from ddism_lab.simulate.codegen import _KernelSpec
from ddism_lab.simulate.context import _Context
from ddism_lab.simulate.params import DesignArrays, Records, Schedule, State, Window
from ddism_lab.simulate.rng import _uniform_np

__all__ = ["Engine", "make_engine"]

log = logging.getLogger("ddism_lab")


class Engine(Protocol):
    """What the loop needs of an engine."""

    compile_s: float

    def warm_up(self, st: State, n_rep: int) -> None:
        """Get ready to run (compile or load the kernel); sets ``compile_s``."""
        ...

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
        self.name = name
        self.module_path = Path(module.__file__)
        self.compile_s = 0.0

    def warm_up(self, st: State, n_rep: int) -> None:
        """Compile (or load from the on-disk cache) before timing: a call with no steps."""
        t0 = time.perf_counter()
        n, m = st.X.shape[1], st.U.shape[1]
        cache = self.module_path.parent / "__pycache__"
        # numba's own cache folder (NUMBA_CACHE_DIR when it is set)
        cache = Path(getattr(getattr(self.fn, "_cache", None), "_cache_path", cache))
        fresh = self.fn.signatures == [] and not any(
            cache.glob(f"{self.module_path.stem}._{self.name}_py-*.nbi")
        )
        if fresh:
            log.info(
                "compiling the simulation kernel %s (%s) ...", self.name, self.module_path.name
            )
        self.advance(st, Records.empty(0, n_rep, n, m), Window(0, 0, 0))
        self.compile_s = time.perf_counter() - t0
        if fresh:
            log.info("compiled the simulation kernel %s in %.1f s", self.name, self.compile_s)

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
    """Plain vectorised reference: one numpy step at a time, same discrete-time algorithm.

    Each class is a block of rows (``X[lo:hi, :n_k]``) with its own plant, dictionary and
    design; the coupling is the pattern's (one class) or one sparse product over the stacked
    states (several classes).
    """

    def __init__(
        self, ctx: _Context, design: DesignArrays, schedule: Schedule, *, integrator: str
    ) -> None:
        self.ctx, self.rk4 = ctx, integrator == "rk4"
        self.schedule = schedule
        rows = np.flatnonzero(design.rep_slot >= 0)
        self.reps = []  # per class: (local rows, slots) of its recorded subsystems
        for c in ctx.classes:
            mine = rows[(rows >= c.lo) & (rows < c.hi)]
            self.reps.append((mine - c.lo, design.rep_slot[mine]))
        self.compile_s = 0.0

    def warm_up(self, st: State, n_rep: int) -> None:
        """Nothing to compile."""

    # ---------------------------------------------------------------- one class's terms
    def _gamma(self, st: State, k: int, X: np.ndarray, t: float) -> np.ndarray:
        p, c = self.schedule, self.ctx.classes[k]
        pk, ac, om, tstep = p.perturbation, p.amplitude[k], p.omega, p.t_step
        S, m = X.shape[0], c.m
        if pk == 1:
            return c.plant.gamma(X, t)
        if pk == 2:
            cph, sph = st.CPH[c.rows, :m], st.SPH[c.rows, :m]
            return ac * (math.sin(om * t) * cph + math.cos(om * t) * sph)
        if pk == 3:
            return st.G[c.rows, :m].copy()
        if pk == 4:
            return np.full((S, m), ac if t >= tstep else 0.0)
        return np.zeros((S, m))

    def _coupling(self, X: np.ndarray) -> list[np.ndarray]:
        """``D_i w_i`` of every class at the (storage-order) states ``X``."""
        ctx = self.ctx
        if ctx.coupling == "matrix":
            stacked = np.concatenate([X[c.rows, : c.n].ravel() for c in ctx.classes])
            W = ctx.M @ stacked
            off = ctx.offsets
            return [
                W[off[k] : off[k + 1]].reshape(c.hi - c.lo, c.n) for k, c in enumerate(ctx.classes)
            ]
        return [self._dw(ctx.network.interconnection.apply(X))]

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

    def _coupled(self, a: int) -> bool:
        pattern = self.ctx.pattern
        return pattern is None or bool(np.any(pattern[a] != 0.0))

    def _deriv(
        self, k: int, X: np.ndarray, DW: np.ndarray, u: np.ndarray, g: np.ndarray,
        fX: np.ndarray | None = None,
    ) -> np.ndarray:  # fmt: skip
        """``f(x) + B (u + gamma) + D w``, nonzero terms added left to right."""
        c = self.ctx.classes[k]
        B = c.B
        d = c.plant.f(X) if fX is None else fX.copy()
        ug = u + g
        for a in range(c.n):
            for j in range(c.m):
                if B[a, j] != 0.0:
                    d[:, a] = d[:, a] + B[a, j] * ug[:, j]
            if self._coupled(a):
                d[:, a] = d[:, a] + DW[:, a]
        return d

    def _ism_law(self, k: int, sig: np.ndarray, phi: float) -> np.ndarray:
        """``Theta sigma / max(|sigma|, phi)`` (eq. ``ISM_U``; the sign of the scalar case)."""
        th = self.ctx.classes[k].Theta[:, None]
        if sig.shape[1] == 1 and phi == 0.0:
            return th * np.sign(sig)
        den = np.sqrt((sig * sig).sum(axis=1)) if sig.shape[1] > 1 else np.abs(sig[:, 0])
        den = np.maximum(den, phi)[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(den > 0.0, th * (sig / np.where(den > 0.0, den, 1.0)), 0.0)

    def _stage(self, st: State, Y: np.ndarray, t: float, U: list[np.ndarray]) -> list:
        """Derivatives of every class at the states ``Y`` with the held inputs ``U``."""
        DWs = self._coupling(Y)
        return [
            self._deriv(k, Y[c.rows, : c.n], DWs[k], U[k], self._gamma(st, k, Y[c.rows, : c.n], t))
            for k, c in enumerate(self.ctx.classes)
        ]

    # ---------------------------------------------------------------- one block
    def advance(self, st: State, rec: Records, window: Window) -> int:
        # a diverging state overflows: the loop reports it (status "diverged"), not numpy
        with np.errstate(over="ignore", invalid="ignore"):
            return self._advance(st, rec, window)

    def _advance(self, st: State, rec: Records, window: Window) -> int:
        ctx, p = self.ctx, self.schedule
        step0, n_steps, recf = window
        ce, dec, ism, pk, hold = p.control_every, p.decimate, p.ism, p.perturbation, p.hold
        dt, h, phi = p.dt, p.h, p.phi
        N = ctx.N
        r = 0
        X = st.X
        for s in range(n_steps + recf):
            k = step0 + s
            commit = s < n_steps
            t = k * dt
            is_ctrl = k % ce == 0
            is_rec = k % dec == 0 or k == p.k_final
            if not commit and not is_rec:
                break
            if pk == 3 and (k % hold == 0 or s == 0):
                q = k // hold
                for j, c in enumerate(ctx.classes):
                    u01 = _uniform_np(
                        st.key[0], ctx.order[c.rows][:, None], np.arange(c.m)[None, :], q
                    )
                    st.G[c.rows, : c.m] = p.amplitude[j] * (2.0 * u01 - 1.0)
            DWs = self._coupling(X)
            ms = su = sx = mg = md = v = mx = 0.0
            Us, D1 = [], []
            for j, c in enumerate(ctx.classes):
                Xk, DW, rows, m = X[c.rows, : c.n], DWs[j], c.rows, c.m
                sig = np.zeros((c.hi - c.lo, m))
                if is_ctrl:
                    Zf = c.dictionary.transform(Xk)
                    u = _dot_seq(c.K, Zf)
                    if ism:
                        us = u
                        zd = _dot_seq(c.CF, Zf) + _dot_seq(c.C, DW)  # eq. transient_new
                        sig = _dot_seq(c.C, Xk) + st.Zeta[rows, :m]
                        u = u - self._ism_law(j, sig, phi)
                        if commit:
                            st.Zeta[rows, :m] = st.Zeta[rows, :m] - h * zd
                            st.Zd[rows, :m], st.Us[rows, :m] = zd, us
                    if commit:
                        st.U[rows, :m] = u
                else:
                    u = st.U[rows, :m].copy()
                    if ism:
                        lag = h - (k % ce) * dt  # zeta on the segment between two samples
                        sig = _dot_seq(c.C, Xk) + (st.Zeta[rows, :m] + lag * st.Zd[rows, :m])
                        us, zd = st.Us[rows, :m], st.Zd[rows, :m]
                g = self._gamma(st, j, Xk, t)
                fX = c.plant.f(Xk)
                if ism and commit:
                    dl = _dot_seq(c.C, self._deriv(j, Xk, DW, us, np.zeros_like(us), fX)) - zd
                    md = max(md, float((dl * dl).sum(axis=1).max()))
                D1.append(self._deriv(j, Xk, DW, u, g, fX))
                Us.append(u)
                # reductions of this step
                ms = max(ms, float((sig * sig).sum(axis=1).max()))
                su += float((u * u).sum())
                sx += float((Xk * Xk).sum())
                if is_rec:
                    mg = max(mg, float((g * g).sum(axis=1).max()))
                    v += float(np.einsum("ia,iab,ib->", Xk, c.P.reshape(-1, c.n, c.n), Xk))
                    mx = max(mx, float(np.abs(Xk).max()))
                    local, slots = self.reps[j]
                    rec.x[r, slots, : c.n] = Xk[local]
                    rec.sigma[r, slots, :m] = sig[local]
                    rec.u[r, slots, :m] = u[local]
            st.acc[1] = max(st.acc[1], ms)
            if k >= p.first_sigma:
                st.acc[0] = max(st.acc[0], ms)
            if is_rec:
                st.acc[5] = max(st.acc[5], mg)
            if ism and commit:
                st.acc[6] = max(st.acc[6], md)
            if k >= p.tail:
                st.acc[3] += sx
                st.acc[4] += 1.0
            if is_rec:
                rec.step[r] = k
                rec.agg[r] = [v, math.sqrt(sx), mx, math.sqrt(ms), math.sqrt(su / N)]
                r += 1
            if not commit:
                break
            st.acc[2] += su
            if self.rk4:
                self._rk4(st, X, t, Us, D1)
            else:
                for c, d1 in zip(ctx.classes, D1, strict=True):
                    X[c.rows, : c.n] = X[c.rows, : c.n] + dt * d1
        return r

    def _rk4(self, st: State, X: np.ndarray, t: float, Us: list, D1: list) -> None:
        """Stages 2-4 of the classical RK4 step from ``X`` (first derivatives ``D1``)."""
        dt = self.schedule.dt
        half = 0.5 * dt
        cls = self.ctx.classes

        def shifted(D: list, step: float) -> np.ndarray:
            Y = X.copy()
            for c, d in zip(cls, D, strict=True):
                Y[c.rows, : c.n] = X[c.rows, : c.n] + step * d
            return Y

        acc = [d.copy() for d in D1]
        D2 = self._stage(st, shifted(D1, half), t + half, Us)
        acc = [a + 2.0 * d for a, d in zip(acc, D2, strict=True)]
        D3 = self._stage(st, shifted(D2, half), t + half, Us)
        acc = [a + 2.0 * d for a, d in zip(acc, D3, strict=True)]
        D4 = self._stage(st, shifted(D3, dt), t + dt, Us)
        for c, a, d in zip(cls, acc, D4, strict=True):
            X[c.rows, : c.n] = X[c.rows, : c.n] + (dt / 6.0) * (a + d)
