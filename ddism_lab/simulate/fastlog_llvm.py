"""The inline ``log`` of :mod:`~ddism_lab.simulate.fastlog` as LLVM IR: a numba intrinsic.

Imported by the generated kernel modules only (it needs numba and llvmlite).
"""

from __future__ import annotations

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

from ddism_lab.simulate.fastlog import _A, _B, _LN2HI, _LN2LO, _TABLE, FAST_LOG_VERSION

__all__ = ["_fast_log"]

_D = ir.DoubleType()
_I64 = ir.IntType(64)


def _f(h: str) -> ir.Constant:
    return ir.Constant(_D, float.fromhex(h))


def _u(v: int) -> ir.Constant:
    return ir.Constant(_I64, v)


def _table(module: ir.Module, name: str, column: int) -> ir.GlobalVariable:
    arr = ir.ArrayType(_D, len(_TABLE))
    g = ir.GlobalVariable(module, arr, name)
    g.initializer = ir.Constant(arr, [float.fromhex(row[column]) for row in _TABLE])
    g.global_constant = True
    g.linkage = "internal"
    return g


def _define(module: ir.Module) -> ir.Function:
    """The module's ``ddism_fast_log`` (built once): glibc's ``__log`` as its FMA build runs."""
    name = f"ddism_fast_log_v{FAST_LOG_VERSION}"
    if name in module.globals:
        return module.globals[name]
    fn = ir.Function(module, ir.FunctionType(_D, [_D]), name)
    fn.linkage = "internal"
    fn.attributes.add("alwaysinline")
    fma = cgutils.get_or_insert_function(module, ir.FunctionType(_D, [_D, _D, _D]), "llvm.fma.f64")
    libm = cgutils.get_or_insert_function(module, ir.FunctionType(_D, [_D]), "llvm.log.f64")
    invc, logc = _table(module, name + "_invc", 0), _table(module, name + "_logc", 1)
    (x,) = fn.args
    blocks = {
        k: fn.append_basic_block(k)
        for k in ("entry", "near", "one", "poly", "far", "special", "main")
    }
    b = ir.IRBuilder(blocks["entry"])
    ix = b.bitcast(x, _I64)
    near = b.icmp_unsigned("<", b.sub(ix, _u(0x3FEE000000000000)), _u(0x3090000000000))
    b.cbranch(near, blocks["near"], blocks["far"])

    b.position_at_end(blocks["near"])  # |x - 1| < 0x1.09p-4: log1p's polynomial
    b.cbranch(b.icmp_unsigned("==", ix, _u(0x3FF0000000000000)), blocks["one"], blocks["poly"])
    b.position_at_end(blocks["one"])
    b.ret(ir.Constant(_D, 0.0))
    b.position_at_end(blocks["poly"])

    def F(p, q, r):  # noqa: N802 - p * q + r rounded once
        return b.call(fma, [p, q, r])

    B = [_f(h) for h in _B]
    r = b.fsub(x, ir.Constant(_D, 1.0))
    r2 = b.fmul(r, r)
    r3 = b.fmul(r, r2)
    p1 = F(r2, B[3], F(r, B[2], B[1]))
    p4 = F(r2, B[6], F(r, B[5], B[4]))
    p7 = F(r3, B[10], F(r2, B[9], F(r, B[8], B[7])))
    q = F(F(p7, r3, p4), r3, p1)
    two27 = ir.Constant(_D, 134217728.0)
    rhi = F(ir.Constant(_D, -134217728.0), r, F(r, two27, r))  # r + w - w, w = r 2^27
    rlo = b.fsub(r, rhi)
    rh2 = b.fmul(rhi, rhi)
    hi = F(rh2, B[0], r)
    lo = F(rh2, B[0], b.fsub(r, hi))
    lo = F(b.fmul(B[0], rlo), b.fadd(r, rhi), lo)
    b.ret(b.fadd(hi, F(q, r3, lo)))

    b.position_at_end(blocks["far"])  # not a positive normal number: libm
    top = b.lshr(ix, _u(48))
    odd = b.icmp_unsigned(">", b.sub(top, _u(0x10)), _u(0x7FDF))
    b.cbranch(odd, blocks["special"], blocks["main"])
    b.position_at_end(blocks["special"])
    b.ret(b.call(libm, [x]))

    b.position_at_end(blocks["main"])  # log(x) = k ln2 + log(c) + log1p(z / c - 1)
    A = [_f(h) for h in _A]
    tmp = b.sub(ix, _u(0x3FE6000000000000))
    i = b.and_(b.lshr(tmp, _u(45)), _u(0x7F))
    kd = b.sitofp(b.ashr(tmp, _u(52)), _D)
    z = b.bitcast(b.sub(ix, b.and_(tmp, _u(0xFFF0000000000000))), _D)
    zero = ir.Constant(ir.IntType(32), 0)
    ci = b.load(b.gep(invc, [zero, i], inbounds=True))
    cl = b.load(b.gep(logc, [zero, i], inbounds=True))
    w = F(kd, _f(_LN2HI), cl)
    r = F(z, ci, ir.Constant(_D, -1.0))
    p1 = F(r, A[2], A[1])
    hi = b.fadd(r, w)
    r2 = b.fmul(r, r)
    lo = F(kd, _f(_LN2LO), b.fadd(b.fsub(w, hi), r))
    p3 = F(r, A[4], A[3])
    lo = F(r2, A[0], lo)
    b.ret(b.fadd(F(b.fmul(r, r2), F(p3, r2, p1), lo), hi))
    return fn


@intrinsic
def _fast_log(typingctx, x):
    """``log(x)``, bitwise glibc's (see the module docstring); numba code only."""
    sig = types.float64(types.float64)

    def codegen(context, builder, signature, args):
        return builder.call(_define(builder.module), args)

    return sig, codegen
