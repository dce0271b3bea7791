"""Safe math expressions from config files, compiled to vectorised numpy callables.

Config files describe dynamics and dictionary terms as strings such as ``"x1**2"``,
``"log(1 + x2**2)"`` or ``"20*sin(100*t)"``.  They are **never** passed to :func:`eval`
or :func:`exec`.  Instead the text is parsed with ``ast.parse(text, mode="eval")``, checked
against a small whitelist (numbers, declared variables, the constants ``pi`` and ``e``,
``+ - * / **``, unary ``+ -`` and calls of the functions in :data:`ALLOWED_FUNCTIONS`), and
turned into a small immutable tree.  Evaluation walks that tree through closures built from
numpy ufuncs; :meth:`Expression.to_source` re-emits Python source from the same validated
tree (used to generate numba kernels).

Examples
--------
>>> import numpy as np
>>> f = compile_expression("log(1 + x2**2)", ("x1", "x2"), key="plant.f[1]")
>>> f(np.array([0.0, 1.0]), np.array([0.0, 2.0]))
array([0.        , 1.60943791])
>>> compile_expression("0", ("x1", "x2"))(np.zeros(3), np.zeros(3))
array([0., 0., 0.])
>>> compile_expression("x1.real", ("x1", "x2"), key="plant.f[1]")  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
ddism_lab.expressions.ExpressionError: plant.f[1]: 'x1.real' is not allowed (attribute access...
"""

from __future__ import annotations

import ast
import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "ALLOWED_FUNCTIONS",
    "CONSTANTS",
    "MAX_DEPTH",
    "MAX_LENGTH",
    "MAX_NODES",
    "SCALAR_HELPERS",
    "Expression",
    "ExpressionError",
    "compile_expression",
    "compile_expressions",
]

MAX_LENGTH = 1000
"""Longest accepted expression text (characters)."""
MAX_DEPTH = 50
"""Deepest accepted nesting of expression nodes (``ast.expr``; a sum of 50 terms fits)."""
MAX_NODES = 500
"""Largest accepted number of expression nodes (``ast.expr``: numbers, names, operations)."""


from ddism_lab.errors import ExpressionError  # noqa: E402 - defined in ddism_lab.errors

# --------------------------------------------------------------------------- scalar helpers
# Used by ``Expression.to_source(module="math")`` for functions without a ``math`` equivalent.
# They are self-contained (no calls to each other) so that each can be ``numba.njit``-ed.


def scalar_heaviside(x: float) -> float:
    """Scalar Heaviside step: 1 for ``x >= 0``, 0 otherwise, nan for nan."""
    if x != x:
        return x
    return 1.0 if x >= 0.0 else 0.0


def scalar_sat(x: float) -> float:
    """Scalar saturation: ``x`` clipped to ``[-1, 1]`` (nan stays nan)."""
    if x > 1.0:
        return 1.0
    if x < -1.0:
        return -1.0
    return x


def scalar_sign(x: float) -> float:
    """Scalar sign: -1, 0 or 1 (nan stays nan)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x * 0.0  # 0.0 for +-0, nan for nan


def scalar_floor(x: float) -> float:
    """Scalar floor returning a float (inf and nan pass through)."""
    return float(math.floor(x)) if math.isfinite(x) else x


def scalar_ceil(x: float) -> float:
    """Scalar ceil returning a float (inf and nan pass through)."""
    return float(math.ceil(x)) if math.isfinite(x) else x


def scalar_minimum(a: float, b: float) -> float:
    """Scalar minimum propagating nan like :func:`numpy.minimum`."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a <= b else b


def scalar_maximum(a: float, b: float) -> float:
    """Scalar maximum propagating nan like :func:`numpy.maximum`."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


def scalar_clip(x: float, lo: float, hi: float) -> float:
    """Scalar ``minimum(maximum(x, lo), hi)``, like :func:`numpy.clip` (nan propagates)."""
    if x != x or lo != lo or hi != hi:
        return math.nan
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


SCALAR_HELPERS: dict[str, Callable[..., float]] = {
    f.__name__: f
    for f in (
        scalar_heaviside,
        scalar_sat,
        scalar_sign,
        scalar_floor,
        scalar_ceil,
        scalar_minimum,
        scalar_maximum,
        scalar_clip,
    )
}
"""Helper functions referenced by ``to_source(module="math")`` output, by name.

Put them (or their ``numba.njit`` versions) into the namespace of the generated code.
"""

# ----------------------------------------------------------------------------- whitelist


@dataclass(frozen=True)
class _Function:
    arity: int
    numpy: Callable[..., Any]
    np_template: str  # "{m}" is the module name, "{0}", "{1}", ... the arguments
    math_template: str


def _f1(np_name: str, math_name: str) -> _Function:
    return _Function(1, getattr(np, np_name), f"{{m}}.{np_name}({{0}})", f"{math_name}({{0}})")


_FUNCTIONS: dict[str, _Function] = {
    "sin": _f1("sin", "math.sin"),
    "cos": _f1("cos", "math.cos"),
    "tan": _f1("tan", "math.tan"),
    "arcsin": _f1("arcsin", "math.asin"),
    "arccos": _f1("arccos", "math.acos"),
    "arctan": _f1("arctan", "math.atan"),
    "sinh": _f1("sinh", "math.sinh"),
    "cosh": _f1("cosh", "math.cosh"),
    "tanh": _f1("tanh", "math.tanh"),
    "exp": _f1("exp", "math.exp"),
    "expm1": _f1("expm1", "math.expm1"),
    "log": _f1("log", "math.log"),
    "log1p": _f1("log1p", "math.log1p"),
    "log10": _f1("log10", "math.log10"),
    "log2": _f1("log2", "math.log2"),
    "sqrt": _f1("sqrt", "math.sqrt"),
    "abs": _f1("abs", "math.fabs"),
    "sign": _f1("sign", "scalar_sign"),
    "floor": _f1("floor", "scalar_floor"),
    "ceil": _f1("ceil", "scalar_ceil"),
    "heaviside": _Function(
        1, lambda a: np.heaviside(a, 1.0), "{m}.heaviside({0}, 1.0)", "scalar_heaviside({0})"
    ),
    "sat": _Function(
        1, lambda a: np.clip(a, -1.0, 1.0), "{m}.clip({0}, -1.0, 1.0)", "scalar_sat({0})"
    ),
    "arctan2": _Function(2, np.arctan2, "{m}.arctan2({0}, {1})", "math.atan2({0}, {1})"),
    "minimum": _Function(2, np.minimum, "{m}.minimum({0}, {1})", "scalar_minimum({0}, {1})"),
    "maximum": _Function(2, np.maximum, "{m}.maximum({0}, {1})", "scalar_maximum({0}, {1})"),
    "clip": _Function(3, np.clip, "{m}.clip({0}, {1}, {2})", "scalar_clip({0}, {1}, {2})"),
}
_ALIASES = {
    "asin": "arcsin",
    "acos": "arccos",
    "atan": "arctan",
    "atan2": "arctan2",
    "min": "minimum",
    "max": "maximum",
}

ALLOWED_FUNCTIONS: frozenset[str] = frozenset(_FUNCTIONS) | frozenset(_ALIASES)
"""Function names that expressions may call (including the aliases asin, atan2, min, ...)."""

CONSTANTS: Mapping[str, float] = {"pi": math.pi, "e": math.e}
"""Named constants usable in expressions."""

_BINOPS: dict[type, tuple[str, Callable[..., Any]]] = {
    ast.Add: ("+", np.add),
    ast.Sub: ("-", np.subtract),
    ast.Mult: ("*", np.multiply),
    ast.Div: ("/", np.divide),
    ast.Pow: ("**", np.power),
}
_UNARYOPS: dict[type, tuple[str, Callable[..., Any]]] = {
    ast.USub: ("-", np.negative),
    ast.UAdd: ("+", np.positive),
}
_BIN_UFUNCS = dict(_BINOPS.values())
_UNARY_UFUNCS = dict(_UNARYOPS.values())
_OP_SYMBOLS = {
    ast.FloorDiv: "//", ast.Mod: "%", ast.MatMult: "@", ast.LShift: "<<", ast.RShift: ">>",
    ast.BitOr: "|", ast.BitXor: "^", ast.BitAnd: "&", ast.Invert: "~", ast.Not: "not",
}  # fmt: skip

# Reasons for refusing node types, with a hint on how to fix them.
_REFUSED: dict[type, str] = {
    ast.Attribute: "attribute access; call functions by bare name, e.g. sin(x1), not np.sin(x1)",
    ast.Subscript: "indexing/subscripts",
    ast.Lambda: "lambda functions",
    ast.ListComp: "comprehensions",
    ast.SetComp: "comprehensions",
    ast.DictComp: "comprehensions",
    ast.GeneratorExp: "comprehensions",
    ast.Compare: "comparisons; use heaviside(...) or sat(...) for switching terms",
    ast.BoolOp: "boolean operators; use heaviside(...) for switching terms",
    ast.IfExp: "conditional expressions; use heaviside(...) for switching terms",
    ast.JoinedStr: "f-strings",
    ast.FormattedValue: "f-strings",
    ast.Starred: "starred arguments",
    ast.NamedExpr: "assignment expressions",
    ast.List: "lists", ast.Tuple: "tuples", ast.Set: "sets", ast.Dict: "dicts",
    ast.Slice: "slices",
    ast.Await: "await", ast.Yield: "yield", ast.YieldFrom: "yield",
}  # fmt: skip

# The validated tree: ("num", float) | ("const", name) | ("var", name)
#   | ("bin", symbol, left, right) | ("unary", symbol, operand) | ("call", name, args)
_Tree = tuple[Any, ...]


def _shown(text: str) -> str:
    return repr(text if len(text) <= 80 else text[:77] + "...")


class _Checker:
    """Validate a parsed expression and convert it into the immutable ``_Tree``."""

    def __init__(self, text: str, variables: tuple[str, ...], key: str) -> None:
        self.text, self.variables, self.key = text, variables, key
        self.free: set[str] = set()

    def guide(self) -> str:
        names = ", ".join(self.variables) if self.variables else "(none)"
        funcs = ", ".join(sorted(ALLOWED_FUNCTIONS))
        return (
            f"expressions may use the variables {names}, the constants pi and e, numbers, "
            f"+ - * / ** and parentheses, and the functions {funcs}"
        )

    def error(self, reason: str, verb: str = "is not allowed") -> ExpressionError:
        return ExpressionError(f"{self.key}: {_shown(self.text)} {verb} ({reason}); {self.guide()}")

    def check_size(self, root: ast.expr) -> None:
        count, stack = 0, [(root, 1)]
        while stack:
            node, depth = stack.pop()
            count += 1
            if depth > MAX_DEPTH:
                raise self.error(f"nesting deeper than {MAX_DEPTH} levels; simplify or split it")
            if count > MAX_NODES:
                raise self.error(f"more than {MAX_NODES} nodes; simplify or split it")
            # only expression nodes count (not operators or Load contexts)
            children = ast.iter_child_nodes(node)
            stack.extend((c, depth + 1) for c in children if isinstance(c, ast.expr))

    def convert(self, node: ast.AST) -> _Tree:
        if isinstance(node, ast.Constant):
            return self.constant(node.value)
        if isinstance(node, ast.Name):
            return self.name(node.id)
        if isinstance(node, ast.BinOp):
            if type(node.op) not in _BINOPS:
                raise self.error(f"operator '{_OP_SYMBOLS.get(type(node.op), '?')}'")
            symbol = _BINOPS[type(node.op)][0]
            return ("bin", symbol, self.convert(node.left), self.convert(node.right))
        if isinstance(node, ast.UnaryOp):
            if type(node.op) not in _UNARYOPS:
                raise self.error(f"operator '{_OP_SYMBOLS.get(type(node.op), '?')}'")
            return ("unary", _UNARYOPS[type(node.op)][0], self.convert(node.operand))
        if isinstance(node, ast.Call):
            return self.call(node)
        reason = _REFUSED.get(type(node), f"{type(node).__name__} syntax")
        raise self.error(reason)

    def constant(self, value: object) -> _Tree:
        if isinstance(value, bool) or value is None or value is Ellipsis:
            raise self.error(f"the literal {value!r}; only real numbers are allowed")
        if isinstance(value, complex):
            raise self.error("complex numbers")
        if isinstance(value, int):
            try:
                return ("num", float(value))
            except OverflowError:
                return ("num", math.inf)
        if isinstance(value, float):
            return ("num", value)
        raise self.error(f"{type(value).__name__} literals; only real numbers are allowed")

    def name(self, name: str) -> _Tree:
        if name.startswith("__"):
            raise self.error(f"dunder name '{name}' (names starting with '__')")
        if name in self.variables:
            self.free.add(name)
            return ("var", name)
        if name in CONSTANTS:
            return ("const", name)
        if name in ALLOWED_FUNCTIONS:
            raise self.error(f"function '{name}' used without calling it, e.g. {name}(x)")
        allowed = ", ".join(self.variables) if self.variables else "(none)"
        raise self.error(f"unknown variable '{name}'; allowed variables are {allowed}")

    def call(self, node: ast.Call) -> _Tree:
        if isinstance(node.func, ast.Attribute):
            raise self.error(_REFUSED[ast.Attribute])
        if not isinstance(node.func, ast.Name):
            raise self.error("calls of anything but a bare function name, e.g. sin(x1)")
        name = node.func.id
        if name.startswith("__"):
            raise self.error(f"dunder name '{name}' (names starting with '__')")
        if name in self.variables or name in CONSTANTS:
            raise self.error(f"'{name}' is not a function; write products with '*', e.g. 2*(x1)")
        if name not in ALLOWED_FUNCTIONS:
            raise self.error(f"unknown function '{name}'")
        if node.keywords:
            raise self.error(f"keyword arguments in {name}(...); pass arguments positionally")
        if any(isinstance(a, ast.Starred) for a in node.args):
            raise self.error("starred arguments")
        canonical = _ALIASES.get(name, name)
        arity = _FUNCTIONS[canonical].arity
        if len(node.args) != arity:
            plural = "argument" if arity == 1 else "arguments"
            raise self.error(f"{name} takes {arity} {plural}, got {len(node.args)}")
        return ("call", canonical, tuple(self.convert(a) for a in node.args))


def _parse(text: object, variables: tuple[str, ...], key: str) -> tuple[_Tree, frozenset[str]]:
    if not isinstance(text, str):
        raise ExpressionError(
            f"{key}: expected an expression string, got {text!r} ({type(text).__name__}); "
            f"write it as a quoted string, e.g. '0' or 'x1**2'"
        )
    checker = _Checker(text, variables, key)
    if len(text) > MAX_LENGTH:
        raise checker.error(f"longer than {MAX_LENGTH} characters ({len(text)})")
    source = text.strip()
    if not source:
        raise checker.error("empty expression; write '0' for a zero term", "is not valid")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            root = ast.parse(source, mode="eval").body
    except SyntaxError as exc:
        where = f" at column {exc.offset}" if exc.offset else ""
        raise checker.error(f"syntax error{where}: {exc.msg}", "is not valid") from None
    except (ValueError, RecursionError, MemoryError) as exc:
        raise checker.error(f"cannot be parsed: {exc}", "is not valid") from None
    checker.check_size(root)
    tree = checker.convert(root)
    return tree, frozenset(checker.free)


def _check_variables(variables: object, key: str) -> tuple[str, ...]:
    if isinstance(variables, str) or not isinstance(variables, Sequence):
        raise ExpressionError(f"{key}: variables must be a sequence of names, got {variables!r}")
    out = tuple(variables)
    for v in out:
        if not isinstance(v, str) or not v.isidentifier() or v.startswith("_"):
            raise ExpressionError(f"{key}: invalid variable name {v!r}")
        if v in ALLOWED_FUNCTIONS or v in CONSTANTS:
            raise ExpressionError(f"{key}: variable name {v!r} clashes with a function/constant")
    if len(set(out)) != len(out):
        raise ExpressionError(f"{key}: duplicate variable names in {out!r}")
    return out


# --------------------------------------------------------------------------- evaluation


def _real_dtype(values: Any) -> type:
    """``np.longdouble`` if any value is a longdouble array or scalar, else ``np.float64``.

    Extended precision is opt-in by the argument type only (``data.precision``): float64 inputs
    always give float64 results, bit for bit as before.
    """
    for v in values:
        if getattr(v, "dtype", None) == np.longdouble and np.longdouble is not np.float64:
            return np.longdouble
    return np.float64


def _build(tree: _Tree) -> Callable[[Mapping[str, np.ndarray]], Any]:
    kind = tree[0]
    if kind in ("num", "const"):
        value = np.float64(tree[1] if kind == "num" else CONSTANTS[tree[1]])
        return lambda env: value
    if kind == "var":
        name = tree[1]
        return lambda env: env[name]
    if kind == "unary":
        ufunc = _UNARY_UFUNCS[tree[1]]
        operand = _build(tree[2])
        return lambda env: ufunc(operand(env))
    if kind == "bin":
        ufunc = _BIN_UFUNCS[tree[1]]
        left, right = _build(tree[2]), _build(tree[3])
        return lambda env: ufunc(left(env), right(env))
    func = _FUNCTIONS[tree[1]].numpy
    args = tuple(_build(a) for a in tree[2])
    return lambda env: func(*(a(env) for a in args))


def _source(tree: _Tree, module: str) -> str:
    kind, scalar = tree[0], module == "math"
    if kind == "num":
        return repr(tree[1]) if math.isfinite(tree[1]) else f"{module}.inf"
    if kind == "const":
        return f"{module}.{tree[1]}"
    if kind == "var":
        return tree[1]
    if kind == "unary":
        return f"({tree[1]}{_source(tree[2], module)})"
    if kind == "bin":
        a, b = _source(tree[2], module), _source(tree[3], module)
        if tree[1] == "**":
            return f"math.pow({a}, {b})" if scalar else f"{module}.power({a}, {b})"
        if tree[1] == "/" and not scalar:
            return f"{module}.divide({a}, {b})"
        return f"({a} {tree[1]} {b})"
    spec = _FUNCTIONS[tree[1]]
    args = [_source(a, module) for a in tree[2]]
    return (spec.math_template if scalar else spec.np_template).format(*args, m=module)


def _affinity(tree: _Tree) -> int:
    """0: no variables, 1: affine in the variables, 2: (possibly) nonlinear."""
    kind = tree[0]
    if kind in ("num", "const"):
        return 0
    if kind == "var":
        return 1
    if kind == "unary":
        return _affinity(tree[2])
    if kind == "call":
        return 0 if all(_affinity(a) == 0 for a in tree[2]) else 2
    symbol, left, right = tree[1], _affinity(tree[2]), _affinity(tree[3])
    if symbol in "+-":
        return max(left, right)
    if symbol == "*":
        return max(left, right) if min(left, right) == 0 else 2
    if symbol == "/":
        return left if right == 0 else 2
    if tree[3] == ("num", 1.0):  # x**1
        return left
    return 0 if left == right == 0 else 2


@dataclass(frozen=True)
class Expression:
    """A validated expression over named variables; call it to evaluate (vectorised).

    Construct it with :func:`compile_expression` (constructing directly validates too).

    Parameters
    ----------
    text : str
        The expression, e.g. ``"cos(x1*x2)"``.
    variables : tuple of str
        Declared variable names, also the positional argument order of :meth:`__call__`.
    key : str
        Config key used in error messages, e.g. ``"plant.f[1]"``.

    Attributes
    ----------
    free_variables : frozenset of str
        The declared variables that actually occur in the expression.

    Examples
    --------
    >>> f = compile_expression("20*sin(100*t)", ("x1", "x2", "t"))
    >>> sorted(f.free_variables)
    ['t']
    >>> f(x1=[1.0, 2.0], x2=0.0, t=0.0)
    array([0., 0.])
    >>> f.to_source()
    '(20.0 * np.sin((100.0 * t)))'
    """

    text: str
    variables: tuple[str, ...]
    key: str = field(default="<expression>", compare=False)
    free_variables: frozenset[str] = field(init=False)
    _tree: _Tree = field(init=False, repr=False, compare=False)
    _evaluate: Callable[..., Any] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        variables = _check_variables(self.variables, self.key)
        tree, free = _parse(self.text, variables, self.key)
        object.__setattr__(self, "variables", variables)
        object.__setattr__(self, "free_variables", free)
        object.__setattr__(self, "_tree", tree)
        object.__setattr__(self, "_evaluate", _build(tree))

    def __reduce__(self) -> tuple[Any, ...]:
        # closures cannot be pickled: rebuild from the text (needed by joblib/dask workers)
        return (type(self), (self.text, self.variables, self.key))

    def __call__(self, *args: Any, **kwargs: Any) -> np.ndarray:
        """Evaluate element-wise with numpy broadcasting.

        Arguments are given positionally in :attr:`variables` order and/or by keyword.
        Variables that do not occur in the expression may be omitted.  The result is a new
        float64 array (``np.longdouble`` when an argument is ``np.longdouble``: the extended
        precision data path) whose shape is the broadcast shape of all supplied arguments (so a
        constant expression still returns an array of the arguments' shape).  Floating-point
        warnings are suppressed: overflow gives inf, invalid operations give nan.

        Returns
        -------
        numpy.ndarray
            Float64 values, shape ``np.broadcast_shapes`` of the supplied arguments.

        Raises
        ------
        TypeError
            On too many, unknown, duplicate, missing or non-real arguments.
        ValueError
            If the argument shapes cannot be broadcast together.
        """
        if len(args) > len(self.variables):
            raise TypeError(
                f"{self.key}: {self.text!r} takes at most {len(self.variables)} positional "
                f"arguments ({', '.join(self.variables)}), got {len(args)}"
            )
        supplied: dict[str, Any] = dict(zip(self.variables, args, strict=False))
        for name, value in kwargs.items():
            if name not in self.variables:
                raise TypeError(f"{self.key}: unknown variable {name!r}; use {self.variables}")
            if name in supplied:
                raise TypeError(f"{self.key}: variable {name!r} given twice")
            supplied[name] = value
        missing = sorted(self.free_variables - supplied.keys())
        if missing:
            raise TypeError(f"{self.key}: {self.text!r} needs the variables {missing}")
        env: dict[str, np.ndarray] = {}
        dtype = _real_dtype(supplied.values())
        for name, value in supplied.items():
            if np.iscomplexobj(value):
                raise TypeError(f"{self.key}: variable {name!r} must be real, got complex")
            try:
                env[name] = np.asarray(value, dtype=dtype)
            except (TypeError, ValueError) as exc:
                raise TypeError(f"{self.key}: variable {name!r} is not numeric: {exc}") from None
        try:
            shape = np.broadcast_shapes(*(a.shape for a in env.values()))
        except ValueError:
            shapes = {k: a.shape for k, a in env.items()}
            raise ValueError(f"{self.key}: argument shapes {shapes} do not broadcast") from None
        with np.errstate(all="ignore"):
            out = self._evaluate(env)
        return np.array(np.broadcast_to(out, shape), dtype=dtype)

    def to_source(self, module: str = "np") -> str:
        """Python source for the expression, re-emitted from the validated tree.

        Parameters
        ----------
        module : str
            Name under which numpy is imported in the target code (default ``"np"``), or
            ``"math"`` for scalar code.  Numpy output uses ``{module}.sin`` etc. and
            ``{module}.divide`` / ``{module}.power`` for ``/`` and ``**`` so division by
            zero and overflow follow IEEE rules even for Python-float operands.  ``"math"``
            output uses ``math.*`` functions, ``math.pow`` for ``**``, and the helpers in
            :data:`SCALAR_HELPERS` (``scalar_heaviside``, ``scalar_sat``, ``scalar_sign``,
            ``scalar_floor``, ``scalar_ceil``, ``scalar_minimum``, ``scalar_maximum``,
            ``scalar_clip``), which must be in the namespace of the generated code.  Scalar
            code gives IEEE inf/nan results when compiled with ``numba.njit(error_model=
            "numpy")``; plain CPython raises on domain errors (e.g. ``log(-1)``, ``1/0``).

        Returns
        -------
        str
            A fully parenthesised Python expression over the variable names.

        Examples
        --------
        >>> e = compile_expression("heaviside(t - 1) + x1**2", ("x1", "t"))
        >>> e.to_source()
        '(np.heaviside((t - 1.0), 1.0) + np.power(x1, 2.0))'
        >>> e.to_source("math")
        '(scalar_heaviside((t - 1.0)) + math.pow(x1, 2.0))'
        """
        if not isinstance(module, str) or not module.isidentifier():
            raise ValueError(f"module must be an identifier, got {module!r}")
        if module in self.variables:
            raise ValueError(f"{self.key}: module name {module!r} clashes with a variable")
        return _source(self._tree, module)

    def is_affine(self) -> bool:
        """Whether the expression is syntactically affine in its variables (and uses one).

        True for e.g. ``"x1"``, ``"2*x1 - x2/3 + 1"``; false for constants like ``"1"`` and
        for anything involving products of variables, powers or function calls of them.

        Examples
        --------
        >>> compile_expression("2*x1 + 1", ("x1",)).is_affine()
        True
        >>> compile_expression("x1*x1", ("x1",)).is_affine()
        False
        """
        return _affinity(self._tree) == 1


def compile_expression(
    text: str, variables: Sequence[str], *, key: str = "<expression>"
) -> Expression:
    """Validate ``text`` and compile it into a vectorised :class:`Expression`.

    Parameters
    ----------
    text : str
        Expression over ``variables``, e.g. ``"log(1 + x2**2)"``.
    variables : sequence of str
        Allowed variable names, in positional call order, e.g. ``("x1", "x2", "t")``.
    key : str, optional
        Config key named in error messages, e.g. ``"plant.f[1]"``.

    Returns
    -------
    Expression

    Raises
    ------
    ExpressionError
        If the text is not a string, is empty, too long or too deep, has a syntax error,
        or uses anything outside the whitelist.

    Examples
    --------
    >>> compile_expression("x1**2", ["x1", "x2"])(3.0, 0.0)
    array(9.)
    """
    return Expression(text, variables, key)  # type: ignore[arg-type]  # normalised on init


def compile_expressions(
    texts: Sequence[str], variables: Sequence[str], *, key: str
) -> list[Expression]:
    """Compile a list of expressions; the i-th error message names ``key[i]``.

    Examples
    --------
    >>> fs = compile_expressions(["x2", "x1**2"], ("x1", "x2"), key="plant.f")
    >>> [f.key for f in fs]
    ['plant.f[0]', 'plant.f[1]']
    >>> compile_expressions(["x2", "x3"], ("x1", "x2"), key="plant.f")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ddism_lab.expressions.ExpressionError: plant.f[1]: 'x3' is not allowed (unknown variable...
    """
    if isinstance(texts, str) or not isinstance(texts, Sequence):
        raise ExpressionError(f"{key}: expected a list of expression strings, got {texts!r}")
    return [compile_expression(t, variables, key=f"{key}[{i}]") for i, t in enumerate(texts)]
