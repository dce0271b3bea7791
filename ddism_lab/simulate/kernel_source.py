"""The generated kernel module: the fused kernels of :mod:`~ddism_lab.simulate.codegen` and the
time-tiled Euler kernel, put together into one source.

The time-tiled kernel (the one-thread Euler kernel of a network coupled by a pattern) advances
``_tile`` steps over one block of rows before it moves on to the next block, so a block's design
rows and states are read from memory once per ``_tile`` steps instead of once per step (at
N = 100,000 the step streams about 270 bytes per subsystem, most of it the design row). A block
carries copies of the rows it reads within ``_tile`` steps (its *ghost* rows, after the block's
own rows and the other blocks' ghosts: rows ``N..``, sources in ``_ghost``, coupled through a CSR
whose edges point at the copies): they start from their sources' state at the start of the
tile and are stepped with the block, so the block's own rows see their neighbours' states at
every step of the tile. The ghosts' values are not used beyond the steps they are valid for
(a ghost at distance ``d`` from the block is exact for ``_tile - d`` steps, which is all its
readers need). Every own row is stepped by the same code with the same inputs as in the
one-step-at-a-time kernel, so the states are bitwise the same; the reductions keep one partial
per (step, chunk) and add them up in chunk order after the tile, so the aggregates are too.
The plan (blocks, ghosts, CSR) is :func:`~ddism_lab.simulate.tiling.plan_tiling`'s.
"""

from __future__ import annotations

from ddism_lab.simulate.codegen import (
    _KERNEL_VERSION,
    _Emitter,
    _gen_globals,
    _gen_kernel,
    _gen_stage1_rows,
    _KernelSpec,
    _partial_stores,
    _reduce_lines,
)
from ddism_lab.simulate.fastlog import FAST_LOG_VERSION
from ddism_lab.simulate.params import kernel_arguments
from ddism_lab.simulate.rng import rng_source
from ddism_lab.simulate.straightline import _FAST_TRIG_SOURCE, _helpers_source

__all__ = ["_gen_tiled_kernel", "_generate_module_source"]

# the per-step flags, as in the one-step kernel
_STEP_FLAGS = (
    "_k = _step0 + _s_",
    "_commit = _s_ < _n_steps",
    "_t = _k * _dt",
    "_is_ctrl = (_k % _control_every) == 0",
    "_lag = _h - (_k % _control_every) * _dt",
    "_is_rec = ((_k % _decimate) == 0) or (_k == _k_final)",
    "if not _commit and not _is_rec:",
    "    break",
    "_need_x2 = _is_rec or _k >= _tail",
    "_po = (_s_ - _t0) * _npart",
)


def _gen_tiled_kernel(e: _Emitter, ks: _KernelSpec, name: str) -> None:
    """The one-thread Euler kernel of a one-class network, ``_tile`` steps per block (see the
    module docstring). ``_seg`` lists each block's row ranges (``lo, hi, chunk``; chunk -1 for
    its ghost rows), ``_bseg`` the segments of each block."""
    (sp,) = ks.classes
    n, m = sp.n, sp.m
    args = kernel_arguments()
    e(f"def {name}(")
    for k in range(0, len(args), 8):
        e("        " + ", ".join(args[k : k + 8]) + ",")
    e("):")
    with e.indent():
        e('"""Advance the network by _n_steps steps, _tile steps per block (generated)."""')
        e(
            "_n_iter = _n_steps + _record_final",
            "_X0 = _X",
            "_N = _bounds[1]",
            "_swapped = False",
            "_held = _control_every > 1",
            "_one = np.uint64(1)",
            "_r = 0",
            "_npart = (_N + _chunk - 1) // _chunk",
            "_nblk = _bseg.shape[0] - 1",
        )
        e("for _t0 in range(0, _n_iter, _tile):")
        with e.indent():
            e("_t1 = min(_n_iter, _t0 + _tile)")
            # the ghost rows start the tile from their sources' state
            e("for _q in range(_ghost.shape[0]):")
            with e.indent():
                e("_gr = _N + _q", "_gs = _ghost[_q]")
                e(*(f"_X[_gr, {a}] = _X[_gs, {a}]" for a in range(n)))
                e(*(f"_Zeta[_gr, {c}] = _Zeta[_gs, {c}]" for c in range(m)))
                e(*(f"_U[_gr, {c}] = _U[_gs, {c}]" for c in range(m)))
                e("if _ism:")
                e(*(f"    _Us[_gr, {c}] = _Us[_gs, {c}]" for c in range(m)))
                e(*(f"    _Zd[_gr, {c}] = _Zd[_gs, {c}]" for c in range(m)))
                e("if _perturbation == 3:")
                e(*(f"    _G[_gr, {c}] = _G[_gs, {c}]" for c in range(m)))
            e("_XT = _X", "_XnT = _Xn", "_rt = _r")
            e("for _b in range(_nblk):")
            with e.indent():
                e("_X = _XT", "_Xn = _XnT", "_r = _rt")
                e("for _s_ in range(_t0, _t1):")
                with e.indent():
                    e(*_STEP_FLAGS)
                    e("if _perturbation == 3 and ((_k % _hold) == 0 or _s_ == 0):")
                    with e.indent():
                        e("_qh = _k // _hold")
                        e("for _q in range(_bseg[_b], _bseg[_b + 1]):")
                        e("    for _i in range(_seg[_q, 0], _seg[_q, 1]):")
                        for j in range(m):
                            e(
                                f"        _G[_i, {j}] = _amplitude[0] * "
                                f"(2.0 * _uniform(_key[0], _gid[_i], {j}, _qh) - 1.0)"
                            )
                    _gen_globals(e, ks, "_X", "_t", 0)
                    e("for _q in range(_bseg[_b], _bseg[_b + 1]):")
                    with e.indent():
                        e("_lo = _seg[_q, 0]", "_hi = _seg[_q, 1]", "_pc = _seg[_q, 2]")
                        _gen_stage1_rows(e, sp, ks.coupling, rk4=False)
                        e("if _pc >= 0:")
                        e(*("    " + ln for ln in _partial_stores("_po + _pc")))
                    e("if _is_rec:", "    _r += 1")
                    e("_X, _Xn = _Xn, _X")
            e("_X = _XT", "_Xn = _XnT", "_r = _rt")
            # the tile's reductions, step by step (partials in chunk order)
            e("for _s_ in range(_t0, _t1):")
            with e.indent():
                e(*_STEP_FLAGS)
                e(*_reduce_lines("_po + "))
                e("_X, _Xn = _Xn, _X", "_swapped = not _swapped")
        e("if _swapped:")
        with e.indent():
            e("for _i in range(_X.shape[0]):")
            with e.indent():
                e("for _a in range(_X.shape[1]):", "    _X0[_i, _a] = _X[_i, _a]")
        e("return _r")


def _generate_module_source(sp: _KernelSpec) -> str:
    """Source of the generated kernel module for ``sp``: ``advance_euler`` (time-tiled for a
    one-class network), ``advance_rk4`` and their parallel ``_par`` variants."""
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
            if name == "advance_euler" and not suffix and sp.coupling == "pattern":
                _gen_tiled_kernel(e, sp, f"_{name}_py")
            else:
                _gen_kernel(e, sp, f"_{name}{suffix}_py", rk4=rk4)
            e("")
    for name in ("advance_euler", "advance_rk4"):
        e(f'{name} = njit(cache=True, error_model="numpy")(_{name}_py)')
        e(f'{name}_par = njit(cache=True, error_model="numpy", parallel=True)(_{name}_par_py)')
    return "\n".join(e.lines) + "\n"
