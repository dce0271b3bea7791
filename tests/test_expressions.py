"""Tests for ddism_lab.expressions: correctness, refusals, fuzzing, source round trips."""

from __future__ import annotations

import math
import pickle
import random
import time

import numpy as np
import pytest

from ddism_lab.expressions import (
    ALLOWED_FUNCTIONS,
    MAX_DEPTH,
    MAX_LENGTH,
    MAX_NODES,
    SCALAR_HELPERS,
    Expression,
    ExpressionError,
    compile_expression,
    compile_expressions,
)

VARS = ("x1", "x2", "t")
RNG = np.random.default_rng(0)
X1 = RNG.uniform(-2, 2, 50)
X2 = RNG.uniform(-2, 2, 50)
T = RNG.uniform(0, 3, 50)

PAPER_CASES = [
    ("x1**2", lambda x1, x2, t: x1**2),
    ("x1*x2", lambda x1, x2, t: x1 * x2),
    ("x2**2", lambda x1, x2, t: x2**2),
    ("log(1 + x2**2)", lambda x1, x2, t: np.log(1 + x2**2)),
    ("log(1 + x1**2)", lambda x1, x2, t: np.log(1 + x1**2)),
    ("cos(x1*x2)", lambda x1, x2, t: np.cos(x1 * x2)),
    ("sin(x1*x2)", lambda x1, x2, t: np.sin(x1 * x2)),
    ("20*sin(100*t)", lambda x1, x2, t: 20 * np.sin(100 * t)),
    ("x1 + x2", lambda x1, x2, t: x1 + x2),
    ("x2", lambda x1, x2, t: x2),
    (
        "x1**2 + x1*x2 + log(1 + x2**2) + cos(x1*x2)",
        lambda x1, x2, t: x1**2 + x1 * x2 + np.log(1 + x2**2) + np.cos(x1 * x2),
    ),
    ("heaviside(t - 1)", lambda x1, x2, t: np.where(t - 1 >= 0, 1.0, 0.0)),
    ("-x1 / (1 + x2**2)", lambda x1, x2, t: -x1 / (1 + x2**2)),
    ("2**-1 * x1", lambda x1, x2, t: 0.5 * x1),
    ("pi*e + sqrt(abs(x1))", lambda x1, x2, t: np.pi * np.e + np.sqrt(np.abs(x1))),
    ("sat(3*x1)", lambda x1, x2, t: np.clip(3 * x1, -1, 1)),
    ("clip(x1, -0.5, x2)", lambda x1, x2, t: np.clip(x1, -0.5, x2)),
    ("atan2(x1, x2) + arctan2(x2, x1)", lambda x1, x2, t: np.arctan2(x1, x2) + np.arctan2(x2, x1)),
    ("min(x1, x2) - maximum(x1, x2)", lambda x1, x2, t: np.minimum(x1, x2) - np.maximum(x1, x2)),
    ("sign(x1) * floor(x2) + ceil(t)", lambda x1, x2, t: np.sign(x1) * np.floor(x2) + np.ceil(t)),
    (
        "tanh(x1) + asin(x2/2) + acos(x1/2)",
        lambda x1, x2, t: np.tanh(x1) + np.arcsin(x2 / 2) + np.arccos(x1 / 2),
    ),
    (
        "log1p(x1**2) + expm1(x2) + log10(t + 1) + log2(t + 1)",
        lambda x1, x2, t: np.log1p(x1**2) + np.expm1(x2) + np.log10(t + 1) + np.log2(t + 1),
    ),
    ("0", lambda x1, x2, t: np.zeros_like(x1)),
    ("  3.5e-1 ", lambda x1, x2, t: np.full_like(x1, 0.35)),
]


@pytest.mark.parametrize(("text", "reference"), PAPER_CASES, ids=[c[0] for c in PAPER_CASES])
def test_matches_numpy(text, reference):
    e = compile_expression(text, VARS, key="k")
    out = e(X1, X2, T)
    assert out.dtype == np.float64 and out.shape == X1.shape
    np.testing.assert_allclose(out, reference(X1, X2, T), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(e(t=T, x2=X2, x1=X1), out)  # by keyword


def test_constants_broadcast_to_argument_shape():
    x = np.zeros(7)
    assert compile_expression("0", ("x1", "x2"))(x, x).shape == (7,)
    g = compile_expression("20*sin(100*t)", VARS)
    out = g(np.zeros(7), np.zeros(7), 0.01)
    np.testing.assert_allclose(out, np.full(7, 20 * np.sin(1.0)))
    assert g(np.zeros((3, 1)), np.zeros(4), 0.0).shape == (3, 4)
    assert compile_expression("1", ())().shape == ()


def test_result_is_fresh_float_array():
    x = np.array([1, 2, 3])  # ints in, float64 out
    e = compile_expression("x1", ("x1",))
    out = e(x)
    assert out.dtype == np.float64
    out[0] = 99.0
    assert x[0] == 1  # no aliasing of the input


def test_unused_variables_may_be_omitted_but_used_ones_not():
    e = compile_expression("x1**2", VARS)
    assert e.free_variables == frozenset({"x1"})
    np.testing.assert_allclose(e(x1=np.array([2.0])), [4.0])
    with pytest.raises(TypeError, match="needs the variables"):
        compile_expression("x1 + t", VARS)(x1=1.0)
    with pytest.raises(TypeError, match="unknown variable"):
        e(x1=1.0, y=2.0)
    with pytest.raises(TypeError, match="given twice"):
        e(1.0, x1=2.0)
    with pytest.raises(TypeError, match="at most 3"):
        e(1.0, 2.0, 3.0, 4.0)
    with pytest.raises(TypeError, match="real"):
        e(np.array([1j]))
    with pytest.raises(ValueError, match="broadcast"):
        compile_expression("x1 + x2", VARS)(np.zeros(2), np.zeros(3))


def test_numerical_warnings_do_not_raise():
    with np.errstate(all="raise"):
        out = compile_expression("log(x1) + 1/x2 + exp(1000*x1)", VARS)(
            np.array([-1.0, 0.0]), np.array([0.0, 1.0])
        )
    assert np.isnan(out[0]) and np.isinf(out[1])


REFUSED = [
    ("x1.real", "attribute access"),
    ("np.sin(x1)", "attribute access"),
    ("x1[0]", "subscripts"),
    ("__import__('os')", "dunder"),
    ("lambda: 1", "lambda"),
    ("[x for x in ()]", "comprehensions"),
    ("x1 < x2", "comparisons"),
    ("x1 and x2", "boolean operators"),
    ("x1 if x1 else x2", "conditional expressions"),
    ("f'{x1}'", "f-strings"),
    ("sin(*x1)", "starred"),
    ("sin(x=x1)", "keyword arguments"),
    ("foo(x1)", "unknown function 'foo'"),
    ("sin(x1, x2)", "sin takes 1 argument, got 2"),
    ("atan2(x1)", "atan2 takes 2 arguments, got 1"),
    ("clip(x1, 1)", "clip takes 3 arguments"),
    ("x1(x2)", "not a function"),
    ("(x1)(x2)", "not a function"),
    ("sin(x1)(x2)", "bare function name"),
    ("sin", "used without calling it"),
    ("x3", "unknown variable 'x3'; allowed variables are x1, x2"),
    ("x1 // x2", "operator '//'"),
    ("x1 % 2", "operator '%'"),
    ("~x1", "operator '~'"),
    ("not x1", "operator 'not'"),
    ("1j", "complex"),
    ("True", "literal True"),
    ("None", "literal None"),
    ("'abc'", "str literals"),
    ("b'abc'", "bytes literals"),
    ("...", "literal Ellipsis"),
    ("(x1, x2)", "tuples"),
    ("[x1]", "lists"),
    ("{x1: 1}", "dicts"),
    ("(y := 1)", "assignment"),
    ("x1 +", "syntax error"),
    ("sin(", "syntax error"),
    ("1 2", "syntax error"),
    ("x1; x2", "syntax error"),
    ("import os", "syntax error"),
    ("", "empty expression"),
    ("   ", "empty expression"),
]


@pytest.mark.parametrize(("text", "fragment"), REFUSED, ids=[r[0] or "empty" for r in REFUSED])
def test_refusals_name_string_key_and_problem(text, fragment):
    with pytest.raises(ExpressionError) as info:
        compile_expression(text, ("x1", "x2"), key="plant.f[1]")
    message = str(info.value)
    assert message.startswith(f"plant.f[1]: {text!r}")
    assert fragment in message
    assert "the variables x1, x2" in message and "sin, sinh" in message  # how to fix it


def test_refuses_non_strings_and_oversized_input():
    for bad in (0, 1.5, None, ["x1"], b"x1"):
        with pytest.raises(ExpressionError, match=r"plant\.f\[0\]: expected an expression string"):
            compile_expression(bad, ("x1",), key="plant.f[0]")
    with pytest.raises(ExpressionError, match="longer than 1000"):
        compile_expression("x1+" * 400 + "x1", ("x1",))
    assert MAX_LENGTH == 1000
    with pytest.raises(ExpressionError, match="nesting deeper"):
        compile_expression("-" * (MAX_DEPTH + 1) + "x1", ("x1",))
    compile_expression("+".join(["x1"] * MAX_DEPTH), ("x1",))  # a 50-term sum is fine
    group = "(" + "*".join(["1"] * 10) + ")"
    with pytest.raises(ExpressionError, match=f"more than {MAX_NODES} nodes"):
        compile_expression("+".join([group] * 30), ("x1",))


def test_variable_declarations_are_checked():
    for bad in ("x1", ("x1", "x1"), ("x 1",), ("sin",), ("pi",), ("_x",), (1,)):
        with pytest.raises(ExpressionError):
            compile_expression("1", bad)


def test_compile_expressions_names_index():
    es = compile_expressions(["x1", "x2**2"], ("x1", "x2"), key="plant.f")
    assert [e.key for e in es] == ["plant.f[0]", "plant.f[1]"]
    with pytest.raises(ExpressionError, match=r"^plant\.gamma\[1\]: 'x1\.imag'"):
        compile_expressions(["0", "x1.imag"], ("x1", "x2"), key="plant.gamma")
    with pytest.raises(ExpressionError, match="list of expression strings"):
        compile_expressions("x1", ("x1",), key="plant.f")


def test_allowed_functions_and_aliases():
    assert {"sin", "asin", "arcsin", "atan2", "min", "max", "clip", "heaviside", "sat"} <= set(
        ALLOWED_FUNCTIONS
    )
    assert "eval" not in ALLOWED_FUNCTIONS and "open" not in ALLOWED_FUNCTIONS
    np.testing.assert_array_equal(
        compile_expression("heaviside(x1)", ("x1",))(np.array([-1.0, 0.0, 2.0])), [0, 1, 1]
    )


def test_equality_hash_pickle_and_affinity():
    a = compile_expression("x1*x2", ("x1", "x2"), key="a")
    b = compile_expression("x1*x2", ("x1", "x2"), key="b")
    assert a == b and hash(a) == hash(b)
    c = pickle.loads(pickle.dumps(a))
    assert isinstance(c, Expression) and c == a and c.key == "a"
    np.testing.assert_allclose(c(2.0, 3.0), 6.0)
    affine = ["x1", "2*x1", "x1/3 - x2 + 1", "-(x1 + pi*x2)", "x1**1"]
    nonlinear = ["1", "x1*x2", "x1**2", "sin(x1)", "1/x1", "abs(x1)", "2**x1"]
    assert all(compile_expression(s, ("x1", "x2")).is_affine() for s in affine)
    assert not any(compile_expression(s, ("x1", "x2")).is_affine() for s in nonlinear)


# ------------------------------------------------------------------------------- fuzzing

NASTY = [
    "__import__('os').system('x')",
    "().__class__.__bases__[0]",
    "().__class__.__bases__[0].__subclasses__()",
    "x1.__class__",
    "open('f')",
    "eval('1')",
    "exec('1')",
    "globals()",
    "lambda: 1",
    "[x for x in ()]",
    "x1 if x1 else x2",
    "f'{x1}'",
    "9**9**9**9",
    "9**9**9",
    "10**400",
    "1" * 999,
    "1e999 - 1e999",
    "(-8)**(1/3)",
    "0/0",
    "1/0",
    "exp(exp(exp(100)))",
    "log(-1)",
    "sqrt(-x1**2 - 1)",
    "-" * 60 + "1",
    "(" * 60 + "1" + ")" * 60,
    "(" * 300 + "1" + ")" * 300,
    "x1\x00",
    "x1\n+\nx2",
    "\\",
    "'''",
    "sin(x1)\n",
    "ｓｉｎ(x1)",
    "x1 := 1",
    "(yield)",
    "await x1",
    "*x1",
    "x1, x2",
    "print(1)",
    "breakpoint()",
    "pi(1)",
    "e.real",
    "sin.__call__(1)",
    "clip(x1, 2, -2)",
    "max(x1, x2, t)",
    "heaviside(0/0)",
    "sign(-0.0)",
    "floor(1e300*1e300)",
]

_TOKENS = (
    "x1 x2 t pi e 0 1 2 3.5 1e3 1e308 9 ( ) ( ) , + - * / ** // % . [ ] { } : ; = == < > "
    "and or not if else lambda for in is None True 'a' \" f' ` @ ~ ^ & | \\ __class__ __import__ "
    "os sin cos log sqrt exp heaviside sat clip atan2 min max abs floor sign arcsin y _ 1j"
).split()
_VALID = [c[0] for c in PAPER_CASES] + ["-x1**-x2", "e**(x1*x2)", "clip(t, -1, 1)"]


def _random_valid(rnd: random.Random, depth: int = 0) -> str:
    """A random expression from the whitelist grammar (may still be refused when too deep)."""
    r = rnd.random()
    if depth > 6 or r < 0.25:
        return rnd.choice(["x1", "x2", "t", "pi", "e", "0", "2", "0.5", "1e308", "1e-300"])
    if r < 0.55:
        op = rnd.choice(["+", "-", "*", "/", "**"])
        return f"({_random_valid(rnd, depth + 1)} {op} {_random_valid(rnd, depth + 1)})"
    if r < 0.65:
        return f"-{_random_valid(rnd, depth + 1)}"
    name = rnd.choice(sorted(ALLOWED_FUNCTIONS))
    arity = {"clip": 3, "arctan2": 2, "atan2": 2, "minimum": 2, "maximum": 2, "min": 2, "max": 2}
    args = ", ".join(_random_valid(rnd, depth + 1) for _ in range(arity.get(name, 1)))
    return f"{name}({args})"


def _fuzz_inputs(seed: int = 1234, n: int = 3000) -> list[str]:
    rnd = random.Random(seed)
    alphabet = "x12t()+-*/.,[]'_ eaisnc09\\\n"
    out = list(NASTY)
    for _ in range(n // 3):  # random expressions from the allowed grammar
        out.append(_random_valid(rnd))
    for _ in range(n // 3):  # token soups
        out.append(" ".join(rnd.choice(_TOKENS) for _ in range(rnd.randint(1, 12))))
    for _ in range(n // 3):  # mutated valid strings
        s = list(rnd.choice(_VALID))
        for _ in range(rnd.randint(1, 3)):
            op, pos = rnd.random(), rnd.randrange(len(s) + 1)
            if op < 0.4:
                s.insert(pos, rnd.choice(alphabet))
            elif op < 0.7 and s:
                del s[min(pos, len(s) - 1)]
            elif s:
                s[min(pos, len(s) - 1)] = rnd.choice(alphabet)
        out.append("".join(s))
    return out


_FUZZ_X = np.array([0.0, -1.0, 2.5, 1e308, -0.0, np.nan, np.inf])


@pytest.mark.filterwarnings("error")
def test_fuzz_compiles_cleanly_or_raises_expression_error():
    compiled = refused = 0
    for text in _fuzz_inputs():
        start = time.perf_counter()
        try:
            expr = compile_expression(text, VARS, key="fuzz")
        except ExpressionError as exc:
            assert "fuzz: " in str(exc)
            refused += 1
            continue
        except Exception as exc:  # pragma: no cover - failure path
            pytest.fail(f"{text!r} raised {type(exc).__name__}: {exc}")
        out = expr(_FUZZ_X, _FUZZ_X[::-1], 0.5)
        assert isinstance(out, np.ndarray) and out.dtype == np.float64
        assert out.shape == _FUZZ_X.shape
        _check_np_round_trip(expr, out)
        assert time.perf_counter() - start < 0.5, text
        compiled += 1
    assert compiled > 1000 and refused > 1000  # the fuzzer exercises both paths


def _check_np_round_trip(expr: Expression, expected: np.ndarray) -> None:
    env = {"x1": _FUZZ_X, "x2": _FUZZ_X[::-1], "t": np.float64(0.5)}
    with np.errstate(all="ignore"):
        value = eval(expr.to_source(), {"np": np, "__builtins__": {}}, env)  # test only
    got = np.broadcast_to(np.asarray(value, dtype=np.float64), expected.shape)
    np.testing.assert_array_equal(got, expected, err_msg=expr.text)


def test_nasty_power_tower_is_fast_and_infinite():
    start = time.perf_counter()
    out = compile_expression("9**9**9**9", ("x1",))(np.zeros(3))
    assert time.perf_counter() - start < 0.5
    assert np.all(np.isinf(out))


@pytest.mark.parametrize("text", [c[0] for c in PAPER_CASES])
def test_to_source_round_trip_numpy_module_alias(text):
    import numpy

    expr = compile_expression(text, VARS)
    env = {"x1": X1, "x2": X2, "t": T}
    value = eval(expr.to_source("numpy"), {"numpy": numpy, "__builtins__": {}}, env)
    np.testing.assert_array_equal(np.broadcast_to(value, X1.shape), expr(X1, X2, T))


@pytest.mark.parametrize("text", [c[0] for c in PAPER_CASES])
def test_to_source_math_matches_on_domain(text):
    expr = compile_expression(text, VARS)
    src = expr.to_source("math")
    assert "np." not in src
    ns = {"math": math, "__builtins__": {}, **SCALAR_HELPERS}
    expected = expr(X1, X2, T)
    got = [eval(src, ns, {"x1": a, "x2": b, "t": c}) for a, b, c in zip(X1, X2, T, strict=True)]
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


def test_scalar_helpers_match_numpy_including_nan():
    xs = [-2.0, -1.0, -0.3, 0.0, -0.0, 0.7, 1.0, 3.0, math.inf, -math.inf, math.nan]
    names = ["sat(x1)", "sign(x1)", "heaviside(x1)", "floor(x1)", "ceil(x1)", "min(x1, 0.5)"]
    names += ["max(0.5, x1)", "clip(x1, -1, 0.5)", "clip(0.2, x1, 1)"]
    for name in names:
        expr = compile_expression(name, ("x1",))
        src = expr.to_source("math")
        got = [eval(src, {"math": math, **SCALAR_HELPERS}, {"x1": x}) for x in xs]
        np.testing.assert_array_equal(got, expr(np.array(xs)), err_msg=name)


def test_to_source_refuses_clashing_module_names():
    with pytest.raises(ValueError, match="identifier"):
        compile_expression("x1", ("x1",)).to_source("np; import os")
    with pytest.raises(ValueError, match="clashes"):
        compile_expression("x1", ("x1", "np")).to_source("np")


def test_math_source_compiles_with_numba():
    numba = pytest.importorskip("numba")
    texts = [
        "x1**2 + x1*x2 + log(1 + x2**2) + cos(x1*x2) + 20*sin(100*t)",
        "sat(x1) + sign(x2) + heaviside(t - 1) + clip(x1, -0.5, x2) + min(x1, t) + max(x2, t)",
        "floor(x1) + ceil(x2) + abs(x1) + atan2(x1, x2) + log(x1 - 10) + 1/(x1 - x1)",
    ]
    helpers = {k: numba.njit(v) for k, v in SCALAR_HELPERS.items()}
    for text in texts:
        expr = compile_expression(text, VARS)
        ns = {"math": math, **helpers}
        exec(f"def kernel(x1, x2, t):\n    return {expr.to_source('math')}\n", ns)  # test only
        kernel = numba.njit(error_model="numpy")(ns["kernel"])
        got = np.array([kernel(a, b, c) for a, b, c in zip(X1, X2, T, strict=True)])
        np.testing.assert_allclose(got, expr(X1, X2, T), rtol=1e-12, atol=1e-12, err_msg=text)
