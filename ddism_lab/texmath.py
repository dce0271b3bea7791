"""Expression strings of the config files (``"x1**2"``, ``"sin(x1*x2)"``) typeset as LaTeX.

The text is parsed by :mod:`ddism_lab.expressions` (the same validated tree the simulator
compiles; read-only use) and printed with mathematical conventions: indices as subscripts,
powers as superscripts, products by juxtaposition, quotients as fractions, ``log`` as ``\\ln``.

Examples
--------
>>> term_to_latex("x1**2")
'x_{1}^{2}'
>>> term_to_latex("x1*x2")
'x_{1} x_{2}'
>>> term_to_latex("log(1 + x2**2)")
'\\\\ln\\\\left(1 + x_{2}^{2}\\\\right)'
>>> term_to_latex("20*sin(100*t)")
'20 \\\\sin\\\\left(100 t\\\\right)'
>>> term_to_latex("not valid (") is None
True
"""

from __future__ import annotations

import math
import re
from typing import Any

__all__ = ["term_to_latex", "tree_to_latex"]

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_NAMED = {
    "sin": r"\sin",
    "cos": r"\cos",
    "tan": r"\tan",
    "sinh": r"\sinh",
    "cosh": r"\cosh",
    "tanh": r"\tanh",
    "exp": r"\exp",
    "log": r"\ln",
    "arcsin": r"\arcsin",
    "asin": r"\arcsin",
    "arccos": r"\arccos",
    "acos": r"\arccos",
    "arctan": r"\arctan",
    "atan": r"\arctan",
    "log10": r"\log_{10}",
    "log2": r"\log_{2}",
    "max": r"\max",
    "min": r"\min",
    "maximum": r"\max",
    "minimum": r"\min",
}
_GREEK = {
    "alpha", "beta", "gamma", "delta", "epsilon", "zeta", "eta", "theta", "kappa", "lambda",
    "mu", "nu", "xi", "rho", "sigma", "tau", "phi", "chi", "psi", "omega",
}  # fmt: skip
# precedence: 1 sum, 2 product/quotient, 3 unary minus, 4 power, 5 atom
_PREC = {"+": 1, "-": 1, "*": 2, "/": 2, "**": 4}


def _var(name: str) -> str:
    m = re.fullmatch(r"([A-Za-z]+)_?(\d+)", name)
    base, sub = (m.group(1), m.group(2)) if m else (name, "")
    if base.lower() in _GREEK:
        base = "\\" + base
    elif len(base) > 1:
        base = rf"\mathrm{{{base}}}"
    return f"{base}_{{{sub}}}" if sub else base


def _num(v: float) -> str:
    if not math.isfinite(v):
        return r"\infty" if v > 0 else r"-\infty"
    if float(v).is_integer() and abs(v) < 1e15:
        return str(int(v))
    text = f"{v:.6g}"
    if "e" in text:
        mant, exp = text.split("e")
        return rf"{mant} \cdot 10^{{{int(exp)}}}"
    return text


def _prec(tree: tuple) -> int:
    kind = tree[0]
    if kind == "bin":
        return _PREC[tree[1]]
    if kind == "unary":
        return 3
    if kind == "num" and tree[1] < 0:
        return 3
    return 5


def _wrap(tree: tuple, need: int) -> str:
    text = tree_to_latex(tree)
    return rf"\left({text}\right)" if _prec(tree) < need else text


def tree_to_latex(tree: Any) -> str:
    """LaTeX (math mode, without ``$``) of a :mod:`ddism_lab.expressions` tree."""
    kind = tree[0]
    if kind == "num":
        return _num(tree[1])
    if kind == "const":
        return r"\pi" if tree[1] == "pi" else "e"
    if kind == "var":
        return _var(tree[1])
    if kind == "unary":
        return f"{'-' if tree[1] == '-' else '+'}{_wrap(tree[2], 3)}"
    if kind == "bin":
        op, a, b = tree[1], tree[2], tree[3]
        if op == "+":
            return f"{_wrap(a, 1)} + {_wrap(b, 1)}"
        if op == "-":
            return f"{_wrap(a, 1)} - {_wrap(b, 2)}"
        if op == "/":
            return rf"\frac{{{tree_to_latex(a)}}}{{{tree_to_latex(b)}}}"
        if op == "**":
            return f"{_wrap(a, 5)}^{{{tree_to_latex(b)}}}"
        left, right = _wrap(a, 2), _wrap(b, 3)
        sep = r" \cdot " if b[0] == "num" or (b[0] == "unary") else " "
        return f"{left}{sep}{right}"
    name, args = tree[1], [tree_to_latex(x) for x in tree[2]]
    if name == "sqrt":
        return rf"\sqrt{{{args[0]}}}"
    if name == "abs":
        return rf"\left|{args[0]}\right|"
    if name == "log1p":
        return rf"\ln\left(1 + {args[0]}\right)"
    if name == "expm1":
        return rf"\left(e^{{{args[0]}}} - 1\right)"
    head = _NAMED.get(name, rf"\operatorname{{{name}}}")
    return rf"{head}\left({', '.join(args)}\right)"


def term_to_latex(text: str, variables: tuple[str, ...] | None = None) -> str | None:
    """A dictionary term / expression string as LaTeX math, or ``None`` if it does not parse.

    Parameters
    ----------
    text : str
        As written in the config (``"x1**2"``).
    variables : tuple of str, optional
        The declared variables; by default every identifier that is not a function or a
        constant.
    """
    from ddism_lab.expressions import ALLOWED_FUNCTIONS, CONSTANTS, compile_expression

    if variables is None:
        names = dict.fromkeys(_IDENT.findall(str(text)))
        variables = tuple(n for n in names if n not in ALLOWED_FUNCTIONS and n not in CONSTANTS)
    try:
        expr = compile_expression(str(text), variables or ("x1",), key="dictionary term")
    except Exception:  # noqa: BLE001 - not an expression (a label): the caller escapes the text
        return None
    return tree_to_latex(expr._tree)
