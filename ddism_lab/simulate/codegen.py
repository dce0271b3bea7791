"""Source of the fused simulation kernel, generated from the validated expressions.

The kernel spec (:class:`_KernelSpec`: classes of subsystems and the coupling kind) names
the cached module; the ``_gen_*`` functions emit one step of the closed loop per class
(coupling, plant and dictionary, controller, transient function, perturbation, mismatch,
records and reductions) into one fused loop. Straight-line code from the expressions comes
from :mod:`~ddism_lab.simulate.straightline`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ddism_lab.dictionary import Dictionary
from ddism_lab.plant import Plant, PlantSpec
from ddism_lab.simulate.fastlog import FAST_LOG_VERSION, fast_log_calls
from ddism_lab.simulate.params import kernel_arguments
from ddism_lab.simulate.rng import rng_source
from ddism_lab.simulate.straightline import _FAST_TRIG_SOURCE, _cse, _helpers_source, _lin

log = logging.getLogger("ddism_lab")


@dataclass(frozen=True)
class _ClassSpec:
    """What the generated code of one class of subsystems depends on.

    ``k`` is the class's position (its rows are ``_bounds[k]:_bounds[k + 1]``, its
    perturbation amplitude ``_amplitude[k]``) and ``gg_base`` the offset of its x-free
    perturbation values in ``_gg``. ``pattern`` is the ``n x n`` coupling block of a one-class
    network (None when the coupling is a general sparse matrix over the stacked states).
    """

    n: int
    m: int
    z: int
    f_src: tuple[str, ...]
    dict_src: tuple[str, ...]
    gamma_src: tuple[str, ...]
    gamma_mode: str  # "global" (x-free, once per step) | "local" (depends on x)
    B: tuple[tuple[float, ...], ...]
    pattern: tuple[tuple[float, ...], ...] | None
    k: int = 0
    gg_base: int = 0

    @classmethod
    def build(
        cls,
        plant: PlantSpec,
        dictionary: Dictionary,
        pattern: np.ndarray | None,
        *,
        k: int = 0,
        gg_base: int = 0,
    ) -> _ClassSpec:
        p = Plant(plant)
        f_src = tuple(e.to_source("math") for e in p._f)
        gam = p._gamma
        # x-free perturbations (the paper's 20 sin(100 t)) are evaluated once per step
        mode = "global" if all(e.free_variables <= {"t"} for e in gam) else "local"
        return cls(
            n=plant.n_states,
            m=plant.n_inputs,
            z=dictionary.n_features,
            f_src=f_src,
            dict_src=tuple(e.to_source("math") for e in dictionary.expressions),
            gamma_src=tuple(e.to_source("math") for e in gam),
            gamma_mode=mode,
            B=tuple(tuple(float(v) for v in row) for row in np.asarray(plant.B, float)),
            pattern=None
            if pattern is None
            else tuple(tuple(float(v) for v in row) for row in np.asarray(pattern, float)),
            k=k,
            gg_base=gg_base,
        )

    @property
    def layout(self) -> dict[str, int]:
        """Offsets of the packed per-subsystem parameter row ``PR[i]``."""
        n, m, z = self.n, self.m, self.z
        off = {"K": 0, "CF": m * z, "C": 2 * m * z}
        off["Theta"] = off["C"] + m * n
        off["L"] = off["Theta"] + 1
        return off

    @property
    def gg_stride(self) -> int:
        """``_gg`` slots per RK stage (m values, or sin/cos of the sine)."""
        return max(self.m, 2)

    def goff(self, stage: int) -> str:
        """Offset in ``_gg`` of this class's values at RK stage ``stage`` (0, 1, 2)."""
        return str(self.gg_base + stage * self.gg_stride)

    @property
    def loops(self) -> bool:
        """Whether the ``m x z`` row products are emitted as loops over a scratch copy of the
        dictionary (and ``x' P x`` as a loop) rather than unrolled: unrolled code grows with
        ``m z`` (1,360 products at n = m = 10, z = 68) and numba's type inference and LLVM
        with it (78 s of compile); the loops add the same terms in the same order."""
        return self.m * self.z > _UNROLL_MAX or self.n * self.n > _UNROLL_MAX

    def coupled(self, a: int) -> bool:
        """Whether state ``a`` receives coupling (always with a general matrix)."""
        return self.pattern is None or any(v != 0.0 for v in self.pattern[a])


@dataclass(frozen=True)
class _KernelSpec:
    """Everything the generated code depends on (its hash names the cached module).

    A homogeneous network is one class with ``coupling="pattern"`` (``D_ij = w_ij pattern``,
    CSR over the subsystems or the all-to-all operator); a network of several classes uses
    ``coupling="matrix"``: one CSR matrix over the stacked states (``D_ij`` blocks of any
    shape, ``n_a x n_b`` across classes), with the rows of class ``k`` contiguous.
    """

    classes: tuple[_ClassSpec, ...]
    coupling: str = "pattern"

    @classmethod
    def build(cls, plant: PlantSpec, dictionary: Dictionary, pattern: np.ndarray) -> _KernelSpec:
        """One class coupled by ``pattern`` (a homogeneous network)."""
        return cls((_ClassSpec.build(plant, dictionary, pattern),), "pattern")

    @classmethod
    def build_classes(cls, classes: Sequence[tuple[PlantSpec, Dictionary]]) -> _KernelSpec:
        """Several classes coupled by a sparse matrix over the stacked states."""
        out, base = [], 0
        for k, (plant, dictionary) in enumerate(classes):
            cs = _ClassSpec.build(plant, dictionary, None, k=k, gg_base=base)
            out.append(cs)
            base += 3 * cs.gg_stride
        return cls(tuple(out), "matrix")

    @property
    def n_max(self) -> int:
        return max(c.n for c in self.classes)

    @property
    def m_max(self) -> int:
        return max(c.m for c in self.classes)

    @property
    def gg_size(self) -> int:
        return sum(3 * c.gg_stride for c in self.classes)


_KERNEL_VERSION = "13"
# the rows of a chunk as unsigned indices: numba then drops the negative-index wraparound of
# every array access in the fused loop (``_i`` is only ever an index)
_ROWS = "for _i in range(np.uint64(_lo), np.uint64(_hi)):"
_UNROLL_MAX = 32  # largest m z (and n^2) whose products are unrolled (the paper's: 9 and 4)


class _Emitter:
    def __init__(self) -> None:
        self.lines: list[str] = []
        self.level = 0

    def __call__(self, *lines: str) -> None:
        for line in lines:
            self.lines.append("    " * self.level + line if line else "")

    def indent(self) -> _Emitter:
        self.level += 1
        return self

    def dedent(self) -> None:
        self.level -= 1

    def __enter__(self) -> _Emitter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.dedent()


def _gen_coupling(e: _Emitter, sp: _ClassSpec, src: str, coupling: str) -> None:
    """``_dw{a}``: the coupling ``D_i w_i`` of row ``_i`` at the states ``src``."""
    n = sp.n
    if coupling == "matrix":
        # one CSR row per stacked state (row _sbase[_i] + a), entries (row, component)
        e("_ib = _sbase[_i]")
        for a in range(n):
            e(f"_dw{a} = 0.0")
            e(f"for _e in range(_indptr[_ib + {a}], _indptr[_ib + {a + 1}]):")
            e(f"    _dw{a} += _weights[_e] * {src}[_indices[_e], _comps[_e]]")
        return
    e("if _all_to_all:")
    with e.indent():
        for a in range(n):
            e(f"_y{a} = _a2a_weight * (_S[{a}] - {src}[_i, {a}])")
    e("else:")
    with e.indent():
        for a in range(n):
            e(f"_y{a} = 0.0")
        e("for _e in range(_indptr[_i], _indptr[_i + _one]):")
        with e.indent():
            e("_j = _indices[_e]", "_w = _weights[_e]")
            for a in range(n):
                e(f"_y{a} += _w * {src}[_j, {a}]")
    # D_i w_i = pattern @ y_i (shared by the plant and the transient function)
    ys = [f"_y{b}" for b in range(n)]
    for a in range(n):
        e(f"_dw{a} = {_lin(sp.pattern[a], ys)}")


def _gen_gamma_local(e: _Emitter, sp: _ClassSpec, goff: str) -> None:
    """Per-subsystem perturbation ``_g{c}`` (``_gp{c}`` holds x-dependent plant values)."""
    m = sp.m
    e("if _perturbation == 1:")
    with e.indent():
        for c in range(m):
            e(f"_g{c} = _gp{c}" if sp.gamma_mode == "local" else f"_g{c} = _gg[{goff} + {c}]")
    e("elif _perturbation == 2:")
    with e.indent():
        for c in range(m):
            e(
                f"_g{c} = _amplitude[{sp.k}] * (_gg[{goff}] * _CPH[_i, {c}]"
                f" + _gg[{goff} + 1] * _SPH[_i, {c}])"
            )
    e("elif _perturbation == 3:")
    with e.indent():
        for c in range(m):
            e(f"_g{c} = _G[_i, {c}]")
    e("elif _perturbation == 4:")
    with e.indent():
        for c in range(m):
            e(f"_g{c} = _gg[{goff} + {c}]")
    e("else:")
    with e.indent():
        for c in range(m):
            e(f"_g{c} = 0.0")


def _gen_plant_block(e: _Emitter, sp: _ClassSpec, *, with_dict: bool, tag: str) -> None:
    """CSE'd plant drift ``_f{a}`` (+ dictionary ``_z{k}``) (+ local gamma ``_gp{c}``); sin, cos
    and log inline (:mod:`~ddism_lab.simulate.straightline`, :mod:`~ddism_lab.simulate.fastlog`)."""
    n = sp.n
    targets = [(f"_f{a}", s) for a, s in enumerate(sp.f_src)]
    if with_dict:
        targets += [(f"_z{n + k}", s) for k, s in enumerate(sp.dict_src)]
    if sp.gamma_mode == "local":
        targets += [(f"_gp{c}", s) for c, s in enumerate(sp.gamma_src)]
    e(*fast_log_calls(_cse(targets, f"_t{tag}_", fast_trig=True)))
    if with_dict:
        for a in range(n):
            e(f"_z{a} = x{a + 1}")


def _gen_derivative(e: _Emitter, sp: _ClassSpec) -> None:
    """``x' = f(x) + B (u + gamma) + D w`` (zero coefficients skipped, left to right)."""
    n, m = sp.n, sp.m
    ug = [f"(_u{c} + _g{c})" for c in range(m)]
    if m > 1 and sum(v != 0.0 for row in sp.B for v in row) > m:  # shared by several rows
        for c in range(m):
            e(f"_ug{c} = _u{c} + _g{c}")
        ug = [f"_ug{c}" for c in range(m)]
    for a in range(n):
        parts = [f"_f{a}"]
        bterm = _lin(sp.B[a], ug)
        if bterm != "0.0":
            parts.append(bterm)
        if sp.coupled(a):
            parts.append(f"_dw{a}")
        e(f"_d{a} = " + " + ".join(parts))


def _gen_controller(e: _Emitter, sp: _ClassSpec, *, rk4: bool) -> None:
    """At a control instant: ``u* = K Z``, sigma, ``u^ISM`` and the ``zeta`` update.

    With the ISM it also keeps ``_us`` (``u*``) and ``_zd`` (``C (F Z + D w)``, the rate of
    ``-zeta``) of this sample for the sliding mismatch (see :func:`_gen_mismatch`).
    """
    n, m, z = sp.n, sp.m, sp.z
    lay = sp.layout
    zs = [f"_z{k}" for k in range(z)]
    if sp.loops:
        for k in range(z):
            e(f"_Zs[{k}] = _z{k}")
        _gen_row_products(e, lay["K"], z, m)
        for c in range(m):
            e(f"_u{c} = _Ws[{c}]")
    else:
        for c in range(m):
            terms = (f"_PR[_i, {lay['K'] + c * z + k}] * {zs[k]}" for k in range(z))
            e(f"_u{c} = " + " + ".join(terms))
    e("if _ism:")
    with e.indent():
        if sp.loops:
            _gen_row_products(e, lay["CF"], z, m)
            for a in range(n):
                e(f"_Ds[{a}] = _dw{a}")
            _gen_row_products(e, lay["C"], n, m, "_Ds", "_Vs")
        for c in range(m):
            # eq. transient_new: zeta' = -C (F Z(x) + D w)
            if sp.loops:
                cf, cd = f"_Ws[{c}]", f"_Vs[{c}]"
            else:
                cf = " + ".join(f"_PR[_i, {lay['CF'] + c * z + k}] * {zs[k]}" for k in range(z))
                cd = " + ".join(f"_PR[_i, {lay['C'] + c * n + a}] * _dw{a}" for a in range(n))
            e(f"_us{c} = _u{c}", f"_zd{c} = ({cf}) + ({cd})")
        _gen_sigma(e, sp)
        _gen_ism_law(e, sp)
        e("if _commit:")
        with e.indent():
            for c in range(m):
                e(f"_Zeta[_i, {c}] = _Zeta[_i, {c}] - _h * _zd{c}")
            # held for the steps between two samples (none when every step samples)
            e("if _held:")
            with e.indent():
                for c in range(m):
                    e(f"_Zd[_i, {c}] = _zd{c}", f"_Us[_i, {c}] = _us{c}")
    # the held input: read between samples and by RK4's later stages
    e("if _commit:" if rk4 else "if _commit and _held:")
    with e.indent():
        for c in range(m):
            e(f"_U[_i, {c}] = _u{c}")


def _gen_row_products(
    e: _Emitter, off: int, z: int, m: int, src: str = "_Zs", dst: str = "_Ws"
) -> None:
    """``dst[c] = sum_k _PR[_i, off + c z + k] src[k]`` as loops, added left to right (the
    order of the unrolled sums, so both give the same numbers). The inputs ``c`` are the inner
    loop: their ``m`` sums are independent chains that the core overlaps."""
    e(f"for _cc in range({m}):", f"    {dst}[_cc] = _PR[_i, {off} + _cc * {z}] * {src}[0]")
    e(f"for _kk in range(1, {z}):")
    with e.indent():
        e(f"_a = {src}[_kk]")
        e(f"for _cc in range({m}):", f"    {dst}[_cc] += _PR[_i, {off} + _cc * {z} + _kk] * _a")


def _gen_mismatch(e: _Emitter, sp: _ClassSpec) -> None:
    """The sliding mismatch ``_pmd = max |C (f(x) + B u* + D w) - C (F Z(x_k) + D w_k)|^2``.

    ``x`` is the current state and ``x_k`` the last sample: between two samples ``sigma``
    moves by ``dt (C B (u^ISM + gamma) + delta)`` per step with this ``delta`` (Lemma 1's
    residual at ``x_k`` plus the drift's variation over the hold), so the sampled loop holds
    ``|sigma| <= h (|C B| (Theta + Gamma) + max |delta|)`` while ``|delta|`` stays below the
    ISM margin (see :func:`~ddism_lab.simulate.bounds.sigma_band`).
    """
    n, m = sp.n, sp.m
    lay = sp.layout
    us = [f"_us{c}" for c in range(m)]
    drifts = []
    for a in range(n):
        drift = [f"_f{a}"]
        bu = _lin(sp.B[a], us)
        if bu != "0.0":
            drift.append(bu)
        if sp.coupled(a):
            drift.append(f"_dw{a}")
        drifts.append(f"({' + '.join(drift)})")
    if m > 1:  # each row's drift once, not once per input
        for a in range(n):
            e(f"_mf{a} = {drifts[a]}")
        drifts = [f"_mf{a}" for a in range(n)]
    if sp.loops:
        for a in range(n):
            e(f"_Ds[{a}] = {drifts[a]}")
        _gen_row_products(e, lay["C"], n, m, "_Ds", "_Vs")
        e("_a = (_Vs[0] - _zd0) * (_Vs[0] - _zd0)")
        for c in range(1, m):
            e(f"_a += (_Vs[{c}] - _zd{c}) * (_Vs[{c}] - _zd{c})")
        e("_pmd = max(_pmd, _a)")
        return
    terms = []
    for c in range(m):
        parts = []
        for a in range(n):
            parts.append(f"_PR[_i, {lay['C'] + c * n + a}] * {drifts[a]}")
        e(f"_dl{c} = " + " + ".join(parts) + f" - _zd{c}")
        terms.append(f"_dl{c} * _dl{c}")
    e("_pmd = max(_pmd, " + " + ".join(terms) + ")")


def _gen_sigma(e: _Emitter, sp: _ClassSpec, *, between: bool = False) -> None:
    """``sigma = C x + zeta``; ``between`` samples with ``zeta`` interpolated to this step.

    The controller integrates ``zeta`` once per sample, a whole period ahead
    (``zeta_{k+1} = zeta_k - h C (F Z + D w)``); between samples the sliding variable is
    measured with ``zeta`` on that segment (``_lag = h - (k mod c) dt`` before its end).
    """
    n, m = sp.n, sp.m
    lay = sp.layout
    if sp.loops:
        _gen_row_products(e, lay["C"], n, m, "_Xs", "_Vs")
    for c in range(m):
        if sp.loops:
            cx = f"_Vs[{c}]"
        else:
            cx = " + ".join(f"_PR[_i, {lay['C'] + c * n + a}] * x{a + 1}" for a in range(n))
        if between:
            e(f"_s{c} = {cx} + (_Zeta[_i, {c}] + _lag * _Zd[_i, {c}])")
        else:
            e(f"_s{c} = {cx} + _Zeta[_i, {c}]")


def _gen_ism_law(e: _Emitter, sp: _ClassSpec) -> None:
    """eq. ISM_U: unit vector (sign for m = 1), optional boundary layer."""
    m = sp.m
    th = f"_PR[_i, {sp.layout['Theta']}]"
    if m == 1:
        e("if _phi == 0.0:")
        with e.indent():
            e(f"_u0 = _u0 - {th} * ((_s0 > 0.0) - (_s0 < 0.0))")
        e("else:")
        e.indent()
        e("_den = abs(_s0)")
    else:
        e("_den = math.sqrt(" + " + ".join(f"_s{c} * _s{c}" for c in range(m)) + ")")
    e("if _den < _phi:", "    _den = _phi")
    e("if _den > 0.0:")
    with e.indent():
        for c in range(m):
            e(f"_u{c} = _u{c} - {th} * (_s{c} / _den)")
    if m == 1:
        e.dedent()


def _gen_stage1(e: _Emitter, ks: _KernelSpec, *, rk4: bool) -> None:
    """First pass of a step: control, records, reductions and (Euler) the update."""
    for sp in ks.classes:
        _gen_stage1_class(e, sp, ks.coupling, rk4=rk4)


def _gen_class_chunks(e: _Emitter, sp: _ClassSpec) -> None:
    """``for _c in prange(...)`` over the chunks of class ``sp.k``'s rows (opens the loop)."""
    k = sp.k
    e(f"for _c in prange(_nch{k}):")
    e.indent()
    e(f"_lo = _lo{k} + _c * _chunk", f"_hi = min(_hi{k}, _lo + _chunk)")


def _gen_stage1_class(e: _Emitter, sp: _ClassSpec, coupling: str, *, rk4: bool) -> None:
    n, m = sp.n, sp.m
    _gen_class_chunks(e, sp)
    with e:
        if sp.loops:  # per chunk, so private to a thread of the parallel kernel
            e(f"_Zs = np.empty({sp.z})", f"_Xs = np.empty({sp.n})", f"_Ds = np.empty({sp.n})")
            e(f"_Ws = np.empty({sp.m})", f"_Vs = np.empty({sp.m})")
        e(
            "_pms = 0.0",
            "_pu2 = 0.0",
            "_px2 = 0.0",
            "_pv = 0.0",
            "_pmx = 0.0",
            "_pmg = 0.0",
            "_pmd = 0.0",
        )
        e(_ROWS)
        with e.indent():
            _gen_coupling(e, sp, "_X", coupling)
            for a in range(n):
                e(f"x{a + 1} = _X[_i, {a}]")
            if sp.loops:
                for a in range(n):
                    e(f"_Xs[{a}] = x{a + 1}")
            e("t = _t")
            for c in range(m):
                e(f"_s{c} = 0.0")
            e("if _is_ctrl:")
            with e.indent():
                _gen_plant_block(e, sp, with_dict=True, tag="c")
                _gen_controller(e, sp, rk4=rk4)
            e("else:")
            with e.indent():
                _gen_plant_block(e, sp, with_dict=False, tag="h")
                for c in range(m):
                    e(f"_u{c} = _U[_i, {c}]")
                e("if _ism:")
                with e.indent():
                    _gen_sigma(e, sp, between=True)
                    for c in range(m):
                        e(f"_us{c} = _Us[_i, {c}]", f"_zd{c} = _Zd[_i, {c}]")
            e("if _ism and _commit:")
            with e.indent():
                _gen_mismatch(e, sp)
            _gen_gamma_local(e, sp, sp.goff(0))
            _gen_derivative(e, sp)
            e("if _commit:")
            with e.indent():
                for a in range(n):
                    if rk4:
                        e(f"_Acc[_i, {a}] = _d{a}", f"_XA[_i, {a}] = x{a + 1} + _hdt * _d{a}")
                    else:
                        e(f"_Xn[_i, {a}] = x{a + 1} + _dt * _d{a}")
            # reductions (every step) -------------------------------------------------
            e("_pms = max(_pms, " + " + ".join(f"_s{c} * _s{c}" for c in range(m)) + ")")
            e("_pu2 += " + " + ".join(f"_u{c} * _u{c}" for c in range(m)))
            e("if _need_x2:")
            with e.indent():
                e("_px2 += " + " + ".join(f"x{a + 1} * x{a + 1}" for a in range(n)))
            e("if _is_rec:")
            with e.indent():
                e("_pmg = max(_pmg, " + " + ".join(f"_g{c} * _g{c}" for c in range(m)) + ")")
                if sp.loops:
                    e("_a = _P[_i, 0] * x1 * x1")
                    e(f"for _kk in range(1, {n * n}):")
                    e(f"    _a += _P[_i, _kk] * _Xs[_kk // {n}] * _Xs[_kk % {n}]")
                    e("_pv += _a")
                else:
                    terms = []
                    for a in range(n):
                        for b in range(n):
                            terms.append(f"_P[_i, {a * n + b}] * x{a + 1} * x{b + 1}")
                    e("_pv += " + " + ".join(terms))
                for a in range(n):
                    e(f"_q = abs(x{a + 1})", "if _q > _pmx:", "    _pmx = _q")
                e("_slot = _rep_slot[_i]")
                e("if _slot >= 0:")
                with e.indent():
                    for a in range(n):
                        e(f"_rec_x[_r, _slot, {a}] = x{a + 1}")
                    for c in range(m):
                        e(f"_rec_sigma[_r, _slot, {c}] = _s{c}", f"_rec_u[_r, _slot, {c}] = _u{c}")
        e(
            f"_part[_pb{sp.k} + _c, 0] = _pms",
            f"_part[_pb{sp.k} + _c, 1] = _pu2",
            f"_part[_pb{sp.k} + _c, 2] = _px2",
            f"_part[_pb{sp.k} + _c, 3] = _pv",
            f"_part[_pb{sp.k} + _c, 4] = _pmx",
            f"_part[_pb{sp.k} + _c, 5] = _pmg",
            f"_part[_pb{sp.k} + _c, 6] = _pmd",
        )


def _gen_stage(e: _Emitter, ks: _KernelSpec, src: str, tvar: str, stage: int, write: str) -> None:
    """RK4 stages 2-4 (plant only, held input)."""
    for sp in ks.classes:
        _gen_stage_class(e, sp, ks.coupling, src, tvar, sp.goff(stage), write)


def _gen_stage_class(
    e: _Emitter, sp: _ClassSpec, coupling: str, src: str, tvar: str, goff: str, write: str
) -> None:
    n, m = sp.n, sp.m
    _gen_class_chunks(e, sp)
    with e:
        e(_ROWS)
        with e.indent():
            _gen_coupling(e, sp, src, coupling)
            for a in range(n):
                e(f"x{a + 1} = {src}[_i, {a}]")
            e(f"t = {tvar}")
            _gen_plant_block(e, sp, with_dict=False, tag="s")
            for c in range(m):
                e(f"_u{c} = _U[_i, {c}]")
            _gen_gamma_local(e, sp, goff)
            _gen_derivative(e, sp)
            for a in range(n):
                e(f"_x0{a} = _X[_i, {a}]")
            for line in write.splitlines():
                for a in range(n):
                    e(line.replace("{a}", str(a)))


def _gen_globals(e: _Emitter, ks: _KernelSpec, src: str, tvar: str, stage: int) -> None:
    """Per-stage quantities shared by all subsystems: all-to-all sums, global gamma."""
    _gen_globals_sums(e, ks, src)
    e(f"t = {tvar}")
    for sp in ks.classes:
        _gen_globals_gamma_only(e, sp, "t", sp.goff(stage))


def _gen_kernel(e: _Emitter, sp: _KernelSpec, name: str, *, rk4: bool) -> None:
    args = kernel_arguments()
    e(f"def {name}(")
    for k in range(0, len(args), 8):
        e("        " + ", ".join(args[k : k + 8]) + ",")
    e("):")
    with e.indent():
        e('"""Advance the network by _n_steps steps (generated; see ddism_lab.simulate)."""')
        e(
            "_n_iter = _n_steps + _record_final",
            "_X0 = _X",
            "_N = _X.shape[0]",
            "_hdt = 0.5 * _dt",
            "_dt6 = _dt / 6.0",
            "_swapped = False",
            "_held = _control_every > 1",
            "_one = np.uint64(1)",
            "_r = 0",
        )
        # class k owns rows _lo{k}.._hi{k} and the partial rows _pb{k}.._pb{k} + _nch{k}
        e("_npart = 0")
        for c in sp.classes:
            j = c.k
            e(
                f"_lo{j} = _bounds[{j}]",
                f"_hi{j} = _bounds[{j + 1}]",
                f"_nch{j} = (_hi{j} - _lo{j} + _chunk - 1) // _chunk",
                f"_pb{j} = _npart",
                f"_npart += _nch{j}",
            )
        e("for _s_ in range(_n_iter):")
        with e.indent():
            e(
                "_k = _step0 + _s_",
                "_commit = _s_ < _n_steps",
                "_t = _k * _dt",
                "_is_ctrl = (_k % _control_every) == 0",
                "_lag = _h - (_k % _control_every) * _dt",
                "_is_rec = ((_k % _decimate) == 0) or (_k == _k_final)",
                "if not _commit and not _is_rec:",
                "    break",
                "_need_x2 = _is_rec or _k >= _tail",
                "if _perturbation == 3 and ((_k % _hold) == 0 or _s_ == 0):",
                "    _qh = _k // _hold",
            )
            for c in sp.classes:
                e(f"    for _i in range(_lo{c.k}, _hi{c.k}):")
                for j in range(c.m):
                    e(
                        f"        _G[_i, {j}] = _amplitude[{c.k}] * "
                        f"(2.0 * _uniform(_key[0], _gid[_i], {j}, _qh) - 1.0)"
                    )
            _gen_globals(e, sp, "_X", "_t", 0)
            if rk4:
                e("if _commit:")
                with e.indent():
                    e("t = _t + _hdt")
                    for c in sp.classes:
                        _gen_globals_gamma_only(e, c, "_t + _hdt", c.goff(1))
                    e("t = _t + _dt")
                    for c in sp.classes:
                        _gen_globals_gamma_only(e, c, "_t + _dt", c.goff(2))
            _gen_stage1(e, sp, rk4=rk4)
            e(
                "_ms = 0.0",
                "_su = 0.0",
                "_sx = 0.0",
                "_sv = 0.0",
                "_mx = 0.0",
                "_mg = 0.0",
                "_md = 0.0",
                "for _c in range(_npart):",
                "    _su += _part[_c, 1]",
                "    _sx += _part[_c, 2]",
                "    _sv += _part[_c, 3]",
                "    if _part[_c, 0] > _ms:",
                "        _ms = _part[_c, 0]",
                "    if _part[_c, 4] > _mx:",
                "        _mx = _part[_c, 4]",
                "    if _part[_c, 5] > _mg:",
                "        _mg = _part[_c, 5]",
                "    if _part[_c, 6] > _md:",
                "        _md = _part[_c, 6]",
                "if _ms > _acc[1]:",
                "    _acc[1] = _ms",
                "if _k >= _first_sigma and _ms > _acc[0]:",
                "    _acc[0] = _ms",
                "if _mg > _acc[5]:",
                "    _acc[5] = _mg",
                "if _md > _acc[6]:",
                "    _acc[6] = _md",
                "if _k >= _tail:",
                "    _acc[3] += _sx",
                "    _acc[4] += 1.0",
                "if _is_rec:",
                "    _rec_step[_r] = _k",
                "    _rec_agg[_r, 0] = _sv",
                "    _rec_agg[_r, 1] = math.sqrt(_sx)",
                "    _rec_agg[_r, 2] = _mx",
                "    _rec_agg[_r, 3] = math.sqrt(_ms)",
                "    _rec_agg[_r, 4] = math.sqrt(_su / _N)",
                "    _r += 1",
                "if not _commit:",
                "    break",
                "_acc[2] += _su",
            )
            if rk4:
                _gen_globals_sums(e, sp, "_XA")
                _gen_stage(
                    e,
                    sp,
                    "_XA",
                    "_t + _hdt",
                    1,
                    "_Acc[_i, {a}] += 2.0 * _d{a}\n_XB[_i, {a}] = _x0{a} + _hdt * _d{a}",
                )
                _gen_globals_sums(e, sp, "_XB")
                _gen_stage(
                    e,
                    sp,
                    "_XB",
                    "_t + _hdt",
                    1,
                    "_Acc[_i, {a}] += 2.0 * _d{a}\n_XA[_i, {a}] = _x0{a} + _dt * _d{a}",
                )
                _gen_globals_sums(e, sp, "_XA")
                _gen_stage(
                    e,
                    sp,
                    "_XA",
                    "_t + _dt",
                    2,
                    "_Xn[_i, {a}] = _x0{a} + _dt6 * (_Acc[_i, {a}] + _d{a})",
                )
            e("_X, _Xn = _Xn, _X", "_swapped = not _swapped")
        e("if _swapped:")
        with e.indent():
            # an explicit loop: the slice assignment ``_X0[:, :] = _X[:, :]`` pulls in numba's
            # broadcasting and shape-mismatch error machinery (about half of the cold compile)
            e("for _i in range(_N):")
            with e.indent():
                e("for _a in range(_X.shape[1]):", "    _X0[_i, _a] = _X[_i, _a]")
        e("return _r")


def _gen_globals_gamma_only(e: _Emitter, sp: _ClassSpec, tvar: str, goff: str) -> None:
    m = sp.m
    if sp.gamma_mode == "global":
        e("if _perturbation == 1:")
        with e.indent():
            prefix = "_tg_" if sp.k == 0 else f"_tg{sp.k}_"
            e(*_cse([(f"_gg[{goff} + {c}]", s) for c, s in enumerate(sp.gamma_src)], prefix))
    e("if _perturbation == 2:")
    with e.indent():
        e(
            f"_gg[{goff}] = math.sin(_omega * ({tvar}))",
            f"_gg[{goff} + 1] = math.cos(_omega * ({tvar}))",
        )
    e("elif _perturbation == 4:")
    with e.indent():
        for c in range(m):
            e(f"_gg[{goff} + {c}] = _amplitude[{sp.k}] if ({tvar}) >= _t_step else 0.0")


def _gen_globals_sums(e: _Emitter, ks: _KernelSpec, src: str) -> None:
    """The all-to-all sums ``_S`` (one-class networks; a matrix coupling has none)."""
    if ks.coupling != "pattern":
        return
    n = ks.classes[0].n
    e("if _all_to_all:")
    with e.indent():
        for a in range(n):
            e(f"_S[{a}] = 0.0")
        e("for _i in range(_N):")
        with e.indent():
            for a in range(n):
                e(f"_S[{a}] += {src}[_i, {a}]")


def _generate_module_source(sp: _KernelSpec) -> str:
    """Source of the generated kernel module for ``sp``."""
    e = _Emitter()
    e(
        f'"""Generated by ddism_lab.simulate (kernel version {_KERNEL_VERSION}); do not edit.',
        "",
        *(
            line
            for c in sp.classes
            for line in (
                f"class {c.k}: plant f: {list(c.f_src)}",
                f"  dictionary terms: {list(c.dict_src)}",
                f"  gamma ({c.gamma_mode}): {list(c.gamma_src)}",
            )
        ),
        f"coupling: {sp.coupling}",
        '"""',
        "import math",
        "",
        "import numpy as np",
        "from numba import njit, prange",
        "",
        f"from ddism_lab.simulate.fastlog_llvm import _fast_log  # inline log, version "
        f"{FAST_LOG_VERSION}",
        "",
    )
    e(*rng_source().splitlines())
    e(*_FAST_TRIG_SOURCE.splitlines())
    e("", *_helpers_source().splitlines(), "")
    for name, rk4 in (("advance_euler", False), ("advance_rk4", True)):
        for suffix in ("", "_par"):
            _gen_kernel(e, sp, f"_{name}{suffix}_py", rk4=rk4)
            e("")
    for name in ("advance_euler", "advance_rk4"):
        e(f'{name} = njit(cache=True, error_model="numpy")(_{name}_py)')
        e(f'{name}_par = njit(cache=True, error_model="numpy", parallel=True)(_{name}_par_py)')
    return "\n".join(e.lines) + "\n"
