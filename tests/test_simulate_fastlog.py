"""The generated kernels' inline ``log`` (:mod:`ddism_lab.simulate.fastlog`) is libm's."""

import math

import numpy as np
import pytest

from ddism_lab.simulate.fastlog import fast_log_calls, host_has_fma


def test_inline_log_is_libms_log_bit_for_bit():
    """``_fast_log`` (glibc's algorithm, operation for operation) against ``math.log`` over the
    ranges the dictionaries reach (``1 + x^2`` from ``x`` near 0 to ``5e5``), random positive bit
    patterns and the special values: a kernel with the inline log gives libm's numbers."""
    numba = pytest.importorskip("numba")
    if not host_has_fma():
        pytest.skip("no FMA on this CPU: the kernels keep libm's log")
    from ddism_lab.simulate.fastlog_llvm import _fast_log

    @numba.njit
    def both(xs, a, b):
        for i in range(xs.size):
            a[i] = _fast_log(xs[i])
            b[i] = math.log(xs[i])

    rng = np.random.default_rng(5)
    M = 400_000
    xs = np.concatenate([
        1.0 + rng.uniform(0.0, 0.07, M),  # the polynomial near 1
        1.0 + rng.uniform(-1.0, 1.0, M) ** 2,
        1.0 + (5e5 * rng.uniform(-1.0, 1.0, M)) ** 2,
        np.exp(rng.uniform(-700.0, 700.0, M)),
        rng.integers(0, 2**63 - 1, M, dtype=np.int64).view(np.float64),  # any sign-free bits
        [0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 5e-324, 2.2250738585072014e-308,
         1.7976931348623157e308, 0.9375, 1.064453125, np.nextafter(1.064453125, 0.0)],
    ])  # fmt: skip
    a, b = np.empty_like(xs), np.empty_like(xs)
    both(xs, a, b)
    same = (a.view(np.int64) == b.view(np.int64)) | (np.isnan(a) & np.isnan(b))
    assert same.all(), xs[~same][:5]


def test_generated_lines_call_the_inline_log_for_math_log_only(monkeypatch):
    import ddism_lab.simulate.fastlog as fl

    monkeypatch.setattr(fl, "host_has_fma", lambda: True)
    lines = ["_t0 = math.log((1.0 + (x2 * x2)))", "_t1 = math.cos(_t0)", "_t2 = np.log(x1)"]
    out = fast_log_calls(lines)
    assert out == ["_t0 = _fast_log(1.0 + x2 * x2)", lines[1], lines[2]]
    monkeypatch.setattr(fl, "host_has_fma", lambda: False)  # no FMA: libm's log stays
    assert fl.fast_log_calls(lines) == lines
