"""Random input-affine plants written as config strings (tests, benchmarks, ``generality``).

A generated subsystem reads (eq. ``final_subsys`` without coupling)

    x' = A x + B (H M(x)) + B gamma(t),

with ``n`` in ``[n_min, n_max]`` states, ``m`` in ``1..n`` inputs, a random linear part ``A``
(open-loop unstable ones included), a matched nonlinearity ``B H M(x)`` built from terms drawn
at random (polynomial, trigonometric, logarithmic, products) and a random dictionary that holds
those terms plus extraneous ones, shuffled. ``B`` is either full (``m = n``, a random
well-conditioned matrix) or under-actuated: the unactuated states form a chain
``x_k' = ... + c_k x_{k+1}`` (``c_k != 0``, upper-Hessenberg ``A``), so ``(A, B)`` is
controllable, and the states are then permuted so the actuated rows are anywhere.

Everything comes out as the strings a user writes in ``conf/plant/*.yaml`` and
``conf/dictionary/*.yaml`` (:attr:`GeneratedPlant.plant`, :attr:`GeneratedPlant.dictionary`),
as a YAML file (:meth:`GeneratedPlant.to_yaml`) and as Hydra overrides
(:meth:`GeneratedPlant.overrides`), so a test drives the same path as ``ddism-lab``.

Examples
--------
>>> g = random_plant(3)
>>> g.n, g.m, len(g.plant["f"]) == g.n, len(g.plant["B"]) == g.n
(..., ..., True, True)
>>> set(g.true_terms) <= set(g.dictionary["terms"])
True
>>> random_plant(3).plant == g.plant  # the seed is the plant
True
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["GeneratedPlant", "random_plant", "random_plants", "term_pool"]


def _num(v: float) -> str:
    """A short decimal literal (4 significant digits)."""
    s = f"{v:.4g}"
    return s if "e" not in s else f"{v:.6f}".rstrip("0").rstrip(".")


def term_pool(n: int) -> dict[str, list[str]]:
    """Candidate nonlinear terms over ``x1..xn`` by family.

    Examples
    --------
    >>> sorted(term_pool(2))
    ['log', 'polynomial', 'product', 'trigonometric']
    >>> 'log(1 + x2**2)' in term_pool(2)['log']
    True
    """
    xs = [f"x{k + 1}" for k in range(n)]
    pairs = [(a, b) for i, a in enumerate(xs) for b in xs[i + 1 :]]
    return {
        "polynomial": [f"{a}**2" for a in xs]
        + [f"{a}*{b}" for a, b in pairs]
        + [f"{a}**3" for a in xs]
        + [f"{a}**2*{b}" for a, b in pairs],
        "trigonometric": [f"sin({a})" for a in xs]
        + [f"cos({a})" for a in xs]
        + [f"sin({a}*{b})" for a, b in pairs]
        + [f"cos({a}*{b})" for a, b in pairs],
        "log": [f"log(1 + {a}**2)" for a in xs],
        "product": [f"{a}*cos({b})" for a, b in pairs] + [f"{b}*sin({a})" for a, b in pairs],
    }


@dataclass(frozen=True)
class GeneratedPlant:
    """A random plant and dictionary as config mappings (the strings a user writes).

    Attributes
    ----------
    seed : int
    plant : dict
        ``name, f, B, gamma, gamma_bound`` (the ``plant`` group).
    dictionary : dict
        ``kind: custom`` and ``terms`` (the ``dictionary`` group; the linear block is implicit).
    true_terms : tuple of str
        Nonlinear terms that really appear in ``f`` (all in the dictionary).
    A, B : ndarray
        Linear part and input matrix (for checks outside the designer only).
    H : ndarray, shape (m, len(true_terms))
        Coefficients of the matched nonlinearity ``B H M_true(x)``.
    open_loop_unstable : bool
        ``max Re eig(A) > 0``.
    """

    seed: int
    plant: dict
    dictionary: dict
    true_terms: tuple[str, ...]
    A: np.ndarray = field(repr=False)
    B: np.ndarray = field(repr=False)
    H: np.ndarray = field(repr=False)
    open_loop_unstable: bool = False

    @property
    def n(self) -> int:
        """States."""
        return self.B.shape[0]

    @property
    def m(self) -> int:
        """Inputs."""
        return self.B.shape[1]

    @property
    def fully_actuated(self) -> bool:
        """``m = n``."""
        return self.m == self.n

    def true_K(self) -> np.ndarray:
        """The nonlinear columns of ``K_i`` that cancel the true nonlinearity exactly.

        Ordered as the dictionary's nonlinear terms: ``-H`` on the true terms, 0 on the
        extraneous ones (``B K_nl = -B H`` and ``B`` has full column rank).
        """
        terms = list(self.dictionary["terms"])
        K = np.zeros((self.m, len(terms)))
        for j, t in enumerate(self.true_terms):
            K[:, terms.index(t)] = -self.H[:, j]
        return K

    def overrides(self) -> list[str]:
        """Hydra overrides that select this plant and dictionary (the CLI's grammar)."""

        def qlist(items) -> str:
            return "[" + ",".join("'" + s + "'" for s in items) + "]"

        B = "[" + ",".join("[" + ",".join(repr(float(v)) for v in r) + "]" for r in self.B) + "]"
        p = self.plant
        return [
            f"plant.name={p['name']}",
            f"plant.f={qlist(p['f'])}",
            f"plant.B={B}",
            f"plant.gamma={qlist(p['gamma'])}",
            f"plant.gamma_bound={p['gamma_bound']!r}",
            "dictionary=custom",
            f"dictionary.terms={qlist(self.dictionary['terms'])}",
        ]

    def to_yaml(self) -> str:
        """The plant and dictionary as one YAML document (``plant:`` and ``dictionary:``)."""
        from omegaconf import OmegaConf

        return OmegaConf.to_yaml({"plant": self.plant, "dictionary": self.dictionary})


def random_plant(
    seed: int,
    *,
    n_range: tuple[int, int] = (2, 5),
    n_true: tuple[int, int] = (1, 3),
    n_extra: tuple[int, int] = (2, 5),
    unstable_fraction: float = 0.5,
    gamma_bound: float | None = None,
) -> GeneratedPlant:
    """One random input-affine plant and dictionary, fixed by ``seed``.

    Parameters
    ----------
    seed : int
    n_range : (int, int)
        Inclusive range of ``n``.
    n_true, n_extra : (int, int)
        Inclusive ranges of the number of true nonlinear terms per plant and of extraneous
        dictionary terms.
    unstable_fraction : float
        Probability that the linear part is made open-loop unstable.
    gamma_bound : float, optional
        Perturbation amplitude ``Gamma`` (default: random in [0, 5], 0 one time in six: no
        perturbation).

    Returns
    -------
    GeneratedPlant
    """
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(0xD15,)))
    n = int(rng.integers(n_range[0], n_range[1] + 1))
    m = int(rng.integers(1, n + 1))
    # linear part: upper Hessenberg with a nonzero superdiagonal on the unactuated chain
    A = np.zeros((n, n))
    k_un = n - m  # states 0..k_un-1 unactuated (before the permutation)
    for k in range(n):
        A[k, : min(k + 1, n)] = rng.uniform(-1.0, 1.0, size=min(k + 1, n)) * (
            rng.random(min(k + 1, n)) < 0.6
        )
        if k < n - 1:
            A[k, k + 1] = rng.choice([-1, 1]) * rng.uniform(0.5, 2.0)
        if k >= k_un:  # actuated rows: anything
            A[k] = rng.uniform(-2.0, 2.0, size=n) * (rng.random(n) < 0.6)
    unstable = rng.random() < unstable_fraction
    ev = np.linalg.eigvals(A)
    if unstable and ev.real.max() <= 0.05:
        A += (0.05 - ev.real.max() + rng.uniform(0.2, 1.0)) * np.eye(n)
    elif not unstable and ev.real.max() >= -0.05:
        A -= (ev.real.max() + 0.05 + rng.uniform(0.1, 1.0)) * np.eye(n)
    Bact = rng.uniform(-1.0, 1.0, size=(m, m)) + np.diag(rng.choice([-1, 1], m) * 1.5)
    while np.linalg.cond(Bact) > 20:
        Bact = rng.uniform(-1.0, 1.0, size=(m, m)) + np.diag(rng.choice([-1, 1], m) * 1.5)
    B = np.zeros((n, m))
    B[k_un:] = Bact
    perm = rng.permutation(n)  # state k of the chain becomes x_{perm[k]}
    P = np.eye(n)[perm]  # new = P^T old coordinates: x_new[perm[k]] = x_old[k]
    A = P.T @ A @ P
    B = P.T @ B
    A = np.round(A, 3)
    B = np.round(B, 3)
    # the nonlinear terms of the true plant and the dictionary's extraneous ones
    pool = term_pool(n)
    families = list(pool)
    all_terms = [t for f in families for t in pool[f]]

    def draw(k: int, exclude: set) -> list[str]:
        out: list[str] = []
        while len(out) < k:
            fam = families[int(rng.integers(len(families)))]
            t = pool[fam][int(rng.integers(len(pool[fam])))]
            if t not in exclude and t not in out:
                out.append(t)
        return out

    true_terms = draw(int(rng.integers(n_true[0], n_true[1] + 1)), set())
    extra = draw(int(rng.integers(n_extra[0], n_extra[1] + 1)), set(true_terms))
    assert set(true_terms) | set(extra) <= set(all_terms)
    H = np.round(rng.uniform(-1.0, 1.0, size=(m, len(true_terms))), 2)
    H[np.abs(H) < 0.1] = 0.5
    # a few entries of H zero: not every input sees every term
    H[rng.random(H.shape) < 0.3] = 0.0
    H[:, ~H.any(axis=0)] = 0.5  # every true term appears somewhere
    terms = true_terms + extra
    order = rng.permutation(len(terms))
    terms = [terms[k] for k in order]
    # f_k = sum_j A_kj x_j + sum_l B_kl sum_t H_lt M_t(x)
    nl = B @ H  # (n, len(true_terms))
    f = []
    for k in range(n):
        parts = [f"{_num(A[k, j])}*x{j + 1}" for j in range(n) if A[k, j] != 0]
        parts += [f"{_num(nl[k, t])}*{true_terms[t]}" for t in range(len(true_terms)) if nl[k, t]]
        expr = " + ".join(parts) if parts else "0"
        f.append(expr.replace("+ -", "- "))
    # matched nonlinear coefficients as written (rounded): recompute H from the strings' numbers
    nl_written = np.array([[float(_num(v)) for v in row] for row in nl])
    H = np.linalg.lstsq(B, nl_written, rcond=None)[0]
    if gamma_bound is None:
        gamma_bound = 0.0 if rng.random() < 1 / 6 else float(np.round(rng.uniform(0.5, 5.0), 2))
    if gamma_bound > 0:
        w = np.round(rng.uniform(5.0, 100.0, size=m), 1)
        amp = gamma_bound / np.sqrt(m)  # |gamma| <= sqrt(m) amp = Gamma
        gamma = [f"{_num(amp)}*sin({_num(wk)}*t)" for wk in w]
        # the bound must hold for the rounded amplitude
        gamma_bound = float(f"{np.sqrt(m) * float(_num(amp)) * (1 + 1e-4):.4g}")
    else:
        gamma = ["0"] * m
    plant = {
        "name": f"random{int(seed)}",
        "f": f,
        "B": [[float(v) for v in row] for row in B],
        "gamma": gamma,
        "gamma_bound": float(gamma_bound),
    }
    dictionary = {"kind": "custom", "terms": terms}
    return GeneratedPlant(
        seed=int(seed),
        plant=plant,
        dictionary=dictionary,
        true_terms=tuple(true_terms),
        A=A,
        B=B,
        H=H,
        open_loop_unstable=bool(np.linalg.eigvals(A).real.max() > 0),
    )


def random_plants(count: int, seed: int = 0, **kwargs) -> list[GeneratedPlant]:
    """``count`` plants from consecutive seeds ``seed, seed + 1, ...``.

    Examples
    --------
    >>> ps = random_plants(20)
    >>> any(p.open_loop_unstable for p in ps) and any(not p.fully_actuated for p in ps)
    True
    """
    return [random_plant(seed + k, **kwargs) for k in range(count)]
