"""Straight-line code from validated expressions: CSE, small powers, inline sin/cos.

:func:`_cse` turns ``(name, math-source)`` pairs (from
:meth:`~ddism_lab.expressions.Expression.to_source`) into assignments with shared temporaries;
:func:`_lin` writes a linear combination with literal coefficients; the generated module
carries ``_FAST_TRIG_SOURCE`` and the expressions' scalar helpers (:func:`_helpers_source`).
"""

from __future__ import annotations

import ast
import copy
import inspect
from collections.abc import Sequence

from ddism_lab.expressions import SCALAR_HELPERS

__all__ = ["_FAST_TRIG_SOURCE", "_cse", "_helpers_source", "_lin"]


# sin/cos of |x| <= pi/4 inline: the kernels of fdlibm/musl (__sin, __cos; < 1 ulp, so within an
# ulp of libm), libm otherwise. On the paper's plant this saves the sincos call of cos(x1 x2) and
# sin(x1 x2) for every subsystem and step once |x1 x2| <= pi/4 (about 15% of a ring step). The
# inline log of fdlibm needs a division and was not faster than libm's; exp/log stay libm calls.
_FAST_TRIG_SOURCE = """
@njit(cache=True, error_model="numpy", inline="always")
def _fast_sin(x):
    if abs(x) <= 0.7853981633974483:
        z = x * x
        w = z * z
        r = 8.33333333332248946124e-03 + z * (-1.98412698298579493134e-04
            + z * 2.75573137070700676789e-06) + z * w * (-2.50507602534068634195e-08
            + z * 1.58969099521155010221e-10)
        return x + z * x * (-1.66666666666666324348e-01 + z * r)
    return math.sin(x)


@njit(cache=True, error_model="numpy", inline="always")
def _fast_cos(x):
    if abs(x) <= 0.7853981633974483:
        z = x * x
        w = z * z
        r = z * (4.16666666666666019037e-02 + z * (-1.38888888888741095749e-03
            + z * 2.48015872894767294178e-05)) + w * w * (-2.75573143513906633035e-07
            + z * (2.08757232129817482790e-09 + z * -1.13596475577881948265e-11))
        hz = 0.5 * z
        w = 1.0 - hz
        return w + (((1.0 - w) - hz) + z * r)
    return math.cos(x)
"""


def _math_call(node: ast.AST, names: tuple[str, ...], n_args: int) -> bool:
    """Whether ``node`` is ``math.<name>(...)`` with one of ``names`` and ``n_args`` arguments."""
    f = getattr(node, "func", None)
    return (
        isinstance(node, ast.Call)
        and isinstance(f, ast.Attribute)
        and isinstance(f.value, ast.Name)
        and f.value.id == "math"
        and f.attr in names
        and len(node.args) == n_args
    )


class _Square(ast.NodeTransformer):
    """Small integer powers as products: ``math.pow(a, 2.0)`` -> ``a * a`` (exact, like
    numpy's fast path), ``3.0`` -> ``a * a * a`` and ``4.0`` -> ``(a * a) * (a * a)`` (within
    an ulp or two of ``pow``, several times faster)."""

    def visit_Call(self, node: ast.Call) -> ast.AST:
        node = self.generic_visit(node)  # type: ignore[assignment]
        if (
            _math_call(node, ("pow",), 2)
            and isinstance(node.args[1], ast.Constant)
            and node.args[1].value in (2.0, 3.0, 4.0)
        ):
            a = node.args[0]

            def sq() -> ast.BinOp:
                return ast.BinOp(left=copy.deepcopy(a), op=ast.Mult(), right=copy.deepcopy(a))

            p = node.args[1].value
            if p == 2.0:
                return sq()
            if p == 3.0:
                return ast.BinOp(left=sq(), op=ast.Mult(), right=copy.deepcopy(a))
            return ast.BinOp(left=sq(), op=ast.Mult(), right=sq())
        return node


class _FastTrig(ast.NodeTransformer):
    """``math.sin``/``math.cos`` -> the inline ``_fast_sin``/``_fast_cos`` of the generated
    module (``_FAST_TRIG_SOURCE``: fdlibm's kernels for ``|x| <= pi/4``, libm beyond)."""

    def visit_Call(self, node: ast.Call) -> ast.AST:
        node = self.generic_visit(node)  # type: ignore[assignment]
        if _math_call(node, ("sin", "cos"), 1):
            return ast.Call(
                func=ast.Name(id=f"_fast_{node.func.attr}", ctx=ast.Load()),
                args=node.args,
                keywords=[],
            )
        return node


class _Hoist(ast.NodeTransformer):
    """Replace repeated sub-expressions by temporaries (common-subexpression elimination)."""

    def __init__(self, counts: dict[str, int], memo: dict[str, str], lines: list[str], prefix: str):
        self.counts, self.memo, self.lines, self.prefix = counts, memo, lines, prefix

    def _hoist(self, node: ast.AST) -> ast.AST:
        key = ast.dump(node)
        if key in self.memo:
            return ast.Name(id=self.memo[key], ctx=ast.Load())
        node = self.generic_visit(node)
        if self.counts.get(key, 0) >= 2:
            name = f"{self.prefix}{len(self.memo)}"
            self.lines.append(f"{name} = {ast.unparse(node)}")
            self.memo[key] = name
            return ast.Name(id=name, ctx=ast.Load())
        return node

    visit_Call = visit_BinOp = visit_UnaryOp = _hoist


def _cse(targets: Sequence[tuple[str, str]], prefix: str, *, fast_trig: bool = False) -> list[str]:
    """Straight-line code assigning each ``(name, math-source)`` with shared temporaries.

    ``fast_trig`` calls the generated module's inline ``_fast_sin``/``_fast_cos`` instead of
    ``math.sin``/``math.cos`` (see ``_FAST_TRIG_SOURCE``).

    Examples
    --------
    >>> for line in _cse([("a", "math.cos((x1 * x2))"), ("b", "(math.cos((x1 * x2)) + 1.0)")],
    ...                  "_c"):
    ...     print(line)
    _c0 = x1 * x2
    _c1 = math.cos(_c0)
    a = _c1
    b = _c1 + 1.0
    """
    trees = []
    for _, src in targets:
        tree = ast.parse(src, mode="eval").body
        tree = _Square().visit(tree)
        if fast_trig:
            tree = _FastTrig().visit(tree)
        trees.append(ast.fix_missing_locations(tree))
    counts: dict[str, int] = {}
    for tree in trees:
        for node in ast.walk(tree):
            if isinstance(node, ast.Call | ast.BinOp | ast.UnaryOp):
                k = ast.dump(node)
                counts[k] = counts.get(k, 0) + 1
    memo: dict[str, str] = {}
    lines: list[str] = []
    hoist = _Hoist(counts, memo, lines, prefix)
    outs = []
    for (name, _), tree in zip(targets, trees, strict=True):
        outs.append(f"{name} = {ast.unparse(hoist.visit(tree))}")
    return lines + outs


def _lin(coeffs: Sequence[float], names: Sequence[str]) -> str:
    """``sum c_k * name_k`` with literal coefficients, skipping zeros (``"0.0"`` if empty)."""
    terms = []
    for c, name in zip(coeffs, names, strict=True):
        if c == 0.0:
            continue
        if c == 1.0:
            terms.append(name)
        elif c == -1.0:
            terms.append(f"(-{name})")
        else:
            terms.append(f"{c!r} * {name}")
    return " + ".join(terms) if terms else "0.0"


def _helpers_source() -> str:
    parts = []
    for name, fn in SCALAR_HELPERS.items():
        src = inspect.getsource(fn)
        parts.append('@njit(cache=True, error_model="numpy")\n' + src)
        assert src.startswith(f"def {name}(")
    return "\n\n".join(parts)
