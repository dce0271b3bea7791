"""Heterogeneous networks (beyond the paper): several classes of subsystems in one network.

Each class has its own true plant (states ``n_c``, inputs ``m_c``), dictionary ``Z_c``, members
and, optionally, its own ``data``/``design``/``ism`` settings (a 3-state class needs another
``T``, a 2-input class ``ism.c_rule=pseudo_inverse``). The coupling block between a receiver
of class ``a`` and a sender of class ``b`` is ``D_ij = w_ij Pi_ab`` with ``Pi_ab`` an
``n_a x n_b`` matrix from ``coupling_patterns`` (default: the rectangular identity), and
``||D_i||`` is computed exactly from the blocks of its senders.

Nothing in the method is specific to one class: Theorem 2 and Lemmas 1/3 are per subsystem,
and Theorem 3 (eq. ``comp con``) only needs ``kappa_i, rho_i, alpha1_i`` and the edges. So
every class runs Algorithm 1 through :func:`ddism_lab.pipeline.design_network` (in parallel
shards, with its own seed stream), and the network certificate is composed once over all
``N`` subsystems. :func:`simulate_mixed` integrates the coupled network with a vectorised
numpy step per class (one sparse product for the coupling): no per-subsystem Python loop.

Config (see ``conf/experiment/mixed_ring.yaml``)::

    classes:
      - name: paper
        plant: {...}            # a full plant spec (as in conf/plant)
        dictionary: {...}       # a dictionary spec (as in conf/dictionary)
        members: {stride: 2, offset: 0}   # or {indices: [...]} or {range: [lo, hi]}
        data: {T: 10}           # overrides of the data / design / ism groups
    coupling_patterns:
      paper<-motor: [[0, 0, 0], [0, 1, 0]]   # receiver<-sender, n_recv x n_send
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from ddism_lab.config import ConfigError, RunSettings, validate_config
from ddism_lab.design.algorithm import DesignBlock
from ddism_lab.design.compose import NetworkCertificate, check_small_gain
from ddism_lab.design.status import Status
from ddism_lab.dictionary import Dictionary
from ddism_lab.network import Network
from ddism_lab.plant import Plant, PlantSpec
from ddism_lab.topology import Interconnection, build_topology
from ddism_lab.util import to_plain

__all__ = [
    "SubsystemClass",
    "MixedNetwork",
    "build_mixed_network",
    "design_mixed",
    "simulate_mixed",
    "MixedDesign",
    "mixed_figures",
    "run_mixed",
]

_OVERRIDABLE = ("data", "design", "ism")


@dataclass
class SubsystemClass:
    """One class of a heterogeneous network.

    Attributes
    ----------
    name : str
    members : ndarray of int
        Sorted global indices of the class's subsystems.
    settings : RunSettings
        The validated settings of the class (global config merged with its overrides).
    plant : PlantSpec
        True dynamics (data collection and simulation only).
    dictionary : Dictionary
        Candidate basis given to the designer.
    """

    name: str
    members: np.ndarray
    settings: RunSettings
    plant: PlantSpec
    dictionary: Dictionary

    @property
    def n_states(self) -> int:
        """``n_c``."""
        return self.plant.n_states

    @property
    def n_inputs(self) -> int:
        """``m_c``."""
        return self.plant.n_inputs


@dataclass
class MixedNetwork:
    """Classes of subsystems over one interconnection (``D_ij = w_ij Pi_{c(i) c(j)}``)."""

    classes: list[SubsystemClass]
    interconnection: Interconnection
    patterns: dict[tuple[int, int], np.ndarray]
    class_of: np.ndarray = field(init=False)
    local_of: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        N = self.interconnection.n_subsystems
        self.class_of = np.full(N, -1, np.int64)
        self.local_of = np.full(N, -1, np.int64)
        for k, c in enumerate(self.classes):
            clash = self.class_of[c.members] >= 0
            if clash.any():
                i = int(c.members[clash][0])
                raise ConfigError(
                    f"classes: subsystem {i} belongs to class "
                    f"{self.classes[self.class_of[i]].name!r} and to {c.name!r}; give every "
                    f"subsystem exactly one class (members: stride/offset, indices or range)"
                )
            self.class_of[c.members] = k
            self.local_of[c.members] = np.arange(c.members.size)
        missing = np.flatnonzero(self.class_of < 0)
        if missing.size:
            raise ConfigError(
                f"classes: {missing.size} subsystem(s) of the N={N} have no class (first: "
                f"{int(missing[0])}); the members of the classes must cover 0..N-1"
            )
        self._csr = self.interconnection.to_scipy().tocsr()

    @property
    def n_subsystems(self) -> int:
        """``N``."""
        return self.interconnection.n_subsystems

    def pattern(self, a: int, b: int) -> np.ndarray:
        """``Pi_ab`` (``n_a x n_b``): receiver class ``a``, sender class ``b``."""
        got = self.patterns.get((a, b))
        if got is not None:
            return got
        return np.eye(self.classes[a].n_states, self.classes[b].n_states)

    def coupling_for(self, k: int, local_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``D_i`` over the senders (zero-padded) and the exact ``||D_i||`` for class ``k`` rows."""
        c = self.classes[k]
        rows = c.members[np.asarray(local_rows, np.int64)]
        csr = self._csr
        blocks, widths = [], []
        for i in rows:
            lo, hi = csr.indptr[i], csr.indptr[i + 1]
            parts = [
                w * self.pattern(k, int(self.class_of[j]))
                for j, w in zip(csr.indices[lo:hi], csr.data[lo:hi], strict=True)
            ]
            Di = np.hstack(parts) if parts else np.zeros((c.n_states, 0))
            blocks.append(Di)
            widths.append(Di.shape[1])
        p = max(widths, default=0)
        D = np.zeros((rows.size, c.n_states, p))
        norms = np.zeros(rows.size)
        for r, Di in enumerate(blocks):
            D[r, :, : Di.shape[1]] = Di
            norms[r] = np.linalg.norm(Di, 2) if Di.size else 0.0
        return D, norms

    def coupling_matrix(self) -> tuple[sp.csr_matrix, np.ndarray]:
        """The sparse ``sum n_i x sum n_i`` matrix of all ``D_ij`` in class-contiguous order.

        Returns the matrix and the offsets of the classes in the stacked state vector (the
        states of class ``k`` are ``X[off[k]:off[k+1]].reshape(S_k, n_k)``).
        """
        sizes = [c.members.size * c.n_states for c in self.classes]
        off = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        # position of subsystem i's first state in the stacked vector
        start = np.empty(self.n_subsystems, np.int64)
        for k, c in enumerate(self.classes):
            start[c.members] = off[k] + np.arange(c.members.size) * c.n_states
        csr = self._csr
        rr, cc, vv = [], [], []
        for i in range(self.n_subsystems):
            a = int(self.class_of[i])
            for j, w in zip(
                csr.indices[csr.indptr[i] : csr.indptr[i + 1]],
                csr.data[csr.indptr[i] : csr.indptr[i + 1]],
                strict=True,
            ):
                blk = w * self.pattern(a, int(self.class_of[j]))
                nz = np.nonzero(blk)
                rr.append(start[i] + nz[0])
                cc.append(start[j] + nz[1])
                vv.append(blk[nz])
        size = int(off[-1])
        if not rr:
            return sp.csr_matrix((size, size)), off
        M = sp.csr_matrix(
            (np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))), shape=(size, size)
        )
        return M, off


# ---------------------------------------------------------------------------- building
def _members(spec: Any, N: int, name: str) -> np.ndarray:
    where = f"classes[{name}].members"
    if not isinstance(spec, Mapping) or len(spec) == 0:
        raise ConfigError(
            f"{where} must be a mapping: {{stride: s, offset: o}}, {{indices: [...]}} or "
            f"{{range: [lo, hi]}}, got {spec!r}"
        )
    if "indices" in spec:
        idx = np.asarray(spec["indices"], dtype=np.int64)
    elif "range" in spec:
        lo, hi = (int(v) for v in spec["range"])
        idx = np.arange(lo, hi, dtype=np.int64)
    elif "stride" in spec:
        s, o = int(spec["stride"]), int(spec.get("offset", 0))
        if s < 1 or o < 0:
            raise ConfigError(f"{where}: stride must be >= 1 and offset >= 0, got {s}, {o}")
        idx = np.arange(o, N, s, dtype=np.int64)
    else:
        raise ConfigError(f"{where}: give one of stride/offset, indices or range, got {spec!r}")
    if idx.size == 0 or idx.min() < 0 or idx.max() >= N or np.unique(idx).size != idx.size:
        raise ConfigError(
            f"{where}: the indices must be distinct, within 0..{N - 1} and not empty "
            f"(got {idx.size} entries)"
        )
    return np.sort(idx)


def _class_settings(plain: dict, spec: Mapping, k: int) -> RunSettings:
    """Validate the global config merged with class ``k``'s plant, dictionary and overrides."""
    name = spec.get("name", f"class{k}")
    for key in ("plant", "dictionary"):
        if not isinstance(spec.get(key), Mapping):
            raise ConfigError(f"classes[{name}].{key} must be given (a mapping, as in conf/{key})")
    cfg = copy.deepcopy(plain)
    cfg.pop("classes", None)
    cfg.pop("coupling_patterns", None)
    cfg["plant"] = dict(spec["plant"])
    cfg["dictionary"] = dict(spec["dictionary"])
    # the per-class view of the topology: the class's own n (patterns are per class pair)
    cfg["topology"] = dict(cfg.get("topology") or {})
    cfg["topology"]["pattern"] = None
    for group in _OVERRIDABLE:
        extra = spec.get(group)
        if extra is None:
            continue
        if not isinstance(extra, Mapping):
            raise ConfigError(f"classes[{name}].{group} must be a mapping of {group}.* overrides")
        merged = dict(cfg.get(group) or {})
        merged.update(extra)
        cfg[group] = merged
    unknown = set(spec) - {"name", "plant", "dictionary", "members", *_OVERRIDABLE}
    if unknown:
        raise ConfigError(
            f"classes[{name}]: unknown key(s) {sorted(unknown)}; allowed: name, plant, "
            f"dictionary, members, data, design, ism"
        )
    try:
        s = validate_config(cfg)
    except ConfigError as exc:
        raise ConfigError(f"classes[{name}]: {exc}") from None
    # an independent seed stream per class (the data of class k never repeat class 0's)
    seed = int(np.random.SeedSequence([s.seed, k]).generate_state(1)[0])
    return dataclasses.replace(s, seed=seed)


def build_mixed_network(cfg: Any) -> MixedNetwork:
    """Build a :class:`MixedNetwork` from a composed config with a ``classes`` list.

    Raises
    ------
    ConfigError
        Naming the class and key: bad members, overlaps or gaps, a bad plant/dictionary, a
        coupling pattern of the wrong shape.
    """
    plain = to_plain(cfg)
    specs = plain.get("classes")
    if not isinstance(specs, list) or not specs:
        raise ConfigError("classes must be a non-empty list of subsystem classes")
    topo = dict(plain.get("topology") or {})
    params = dict(topo.get("params") or {})
    n_sub, weight = topo.get("n_subsystems"), topo.get("weight")
    net = build_topology(
        str(topo["name"]),
        None if n_sub is None else int(n_sub),
        None if weight is None else float(weight),
        **params,
    )
    N = net.n_subsystems
    classes = []
    names = []
    for k, spec in enumerate(specs):
        if not isinstance(spec, Mapping):
            raise ConfigError(f"classes[{k}] must be a mapping, got {spec!r}")
        name = str(spec.get("name", f"class{k}"))
        if name in names:
            raise ConfigError(f"classes: the name {name!r} is used twice")
        names.append(name)
        s = _class_settings(plain, spec, k)
        plant = PlantSpec.from_config(s.plant, key=f"classes[{name}].plant")
        Plant(plant)
        dcfg = dict(s.dictionary)
        dcfg.setdefault("n_states", plant.n_states)
        dictionary = Dictionary.from_config(dcfg, key=f"classes[{name}].dictionary")
        classes.append(
            SubsystemClass(name, _members(spec.get("members"), N, name), s, plant, dictionary)
        )
    patterns: dict[tuple[int, int], np.ndarray] = {}
    for key, mat in (plain.get("coupling_patterns") or {}).items():
        try:
            recv, send = (names.index(p.strip()) for p in str(key).split("<-"))
        except ValueError:
            raise ConfigError(
                f"coupling_patterns key {key!r}: write 'receiver<-sender' with class names "
                f"from {names}"
            ) from None
        M = np.asarray(mat, dtype=float)
        want = (classes[recv].n_states, classes[send].n_states)
        if M.shape != want:
            raise ConfigError(
                f"coupling_patterns[{key!r}] has shape {M.shape}; it must be n_recv x n_send "
                f"= {want[0]} x {want[1]}"
            )
        patterns[(recv, send)] = M
    return MixedNetwork(classes, net, patterns)


# ---------------------------------------------------------------------------- design
class _ClassView(Network):
    """One class seen by :func:`ddism_lab.pipeline.design_network` (local indices 0..S-1).

    Its interconnection has no edges: Algorithm 1 composes each class on its own (every
    subsystem verified) and :func:`design_mixed` composes Theorem 3 over the whole network.
    """

    def __init__(self, mixed: MixedNetwork, k: int) -> None:
        c = mixed.classes[k]
        S = int(c.members.size)
        empty = Interconnection(
            f"class:{c.name}",
            S,
            "sparse",
            np.zeros(S + 1, np.int64),
            np.zeros(0, np.int64),
            np.zeros(0),
        )
        super().__init__(c.plant, c.dictionary, empty, np.eye(c.n_states))
        self._mixed, self._k = mixed, k

    def D_norm(self) -> np.ndarray:  # noqa: D102 - see Network.D_norm
        return self._mixed.coupling_for(self._k, np.arange(self.n_subsystems))[1]

    def coupling_for(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # noqa: D102
        return self._mixed.coupling_for(self._k, rows)


@dataclass
class MixedDesign:
    """Per-class design blocks (local indices) and the network certificate (global indices)."""

    network: MixedNetwork
    blocks: list[DesignBlock]
    certificate: NetworkCertificate
    reports: list[list]
    wall_s: float

    def global_scalar(self, key: str) -> np.ndarray:
        """A per-subsystem scalar (e.g. ``alpha1``) in global order, shape (N,)."""
        out = np.full(self.network.n_subsystems, np.nan)
        for c, b in zip(self.network.classes, self.blocks, strict=True):
            out[c.members[b.index]] = b.scalars[key]
        return out

    def ok(self) -> np.ndarray:
        """Verified subsystems in global order, shape (N,)."""
        out = np.zeros(self.network.n_subsystems, bool)
        for c, b in zip(self.network.classes, self.blocks, strict=True):
            out[c.members[b.index]] = b.ok
        return out

    def summary(self) -> dict:
        """JSON-able per-class summary and the network certificate."""
        classes = []
        for c, b, rep in zip(self.network.classes, self.blocks, self.reports, strict=True):
            counts = np.bincount(b.status.astype(int), minlength=len(Status))
            K1 = np.abs(b.K[:, :, : c.n_states])
            classes.append(
                {
                    "name": c.name,
                    "n_subsystems": int(c.members.size),
                    "n_states": c.n_states,
                    "n_inputs": c.n_inputs,
                    "z": c.dictionary.n_features,
                    "dictionary": list(c.dictionary.feature_names),
                    "T": sorted({int(t) for t in b.T}),
                    "n_certified": int(b.ok.sum()),
                    "failures": {
                        Status(k).label: int(v) for k, v in enumerate(counts) if v and k != 0
                    },
                    "alpha1_min": float(np.nanmin(b.scalars["alpha1"], initial=np.inf)),
                    "max_abs_K_linear": float(np.nanmax(K1, initial=0.0)),
                    "Theta": float(np.nanmax(b.scalars["Theta"], initial=np.nan)),
                    "rounds": [r.to_dict() for r in rep],
                }
            )
        cert = self.certificate.to_dict()
        return {
            "N": self.network.n_subsystems,
            "classes": classes,
            "certified": bool(self.certificate.certified),
            "kappa": self.certificate.kappa,
            "alpha1": self.certificate.alpha1,
            "max_Xi": cert["max_Xi"],
            "binding": cert["binding"],
            "composition_message": self.certificate.message,
            "design_wall_s": self.wall_s,
        }


def design_mixed(mixed: MixedNetwork, *, log_fn=None) -> MixedDesign:
    """Algorithm 1 per class (parallel shards), then Theorem 3 over the whole network.

    Returns
    -------
    MixedDesign
    """
    from ddism_lab.pipeline import design_network

    t0 = time.perf_counter()
    blocks, reports = [], []
    for k, c in enumerate(mixed.classes):
        view = _ClassView(mixed, k)
        if log_fn:
            log_fn(f"class {c.name}: {c.members.size} subsystem(s), n={c.n_states}, m={c.n_inputs}")
        block, _, rep, _ = design_network(view, c.settings, log_fn=log_fn)
        blocks.append(block)
        reports.append(rep)
    design = MixedDesign(mixed, blocks, None, reports, 0.0)  # type: ignore[arg-type]
    g = design.global_scalar
    design.certificate = check_small_gain(
        mixed.interconnection, g("kappa"), g("rho"), g("alpha1"), g("alpha2"), design.ok()
    )
    design.wall_s = time.perf_counter() - t0
    return design


# ---------------------------------------------------------------------------- simulation
def _columns(exprs, names: tuple[str, ...], extra: dict | None = None):
    """A fast evaluator of validated expressions for a (S, n) batch: ``X -> (S, len(exprs))``.

    Calls the expressions' compiled trees directly (their argument checks cost more than the
    arithmetic for a few dozen subsystems per step); the trees are the validated ones.
    """
    fns = [e._evaluate for e in exprs]

    def f(X: np.ndarray, **kw) -> np.ndarray:
        env = {nm: X[:, k] for k, nm in enumerate(names)}
        env.update(kw)
        out = np.empty((X.shape[0], len(fns)))
        for j, fn in enumerate(fns):
            out[:, j] = fn(env)
        return out

    return f


def simulate_mixed(
    design: MixedDesign,
    *,
    controller: str = "ism",
    x0: float = 1.0,
    horizon: float = 3.0,
    dt: float = 1e-4,
    seed: int = 0,
    record_every: int = 100,
    converge_tol: float = 0.05,
    clf_floor_factor: float = 2.0,
) -> dict:
    """Euler simulation of the coupled heterogeneous network (plant perturbations on).

    The controller is the one of the homogeneous simulator: ``u_i = K_i Z_i(x_i)`` plus, for
    ``controller="ism"``, the unit-vector law ``-Theta_i sigma_i / |sigma_i|`` (eq. ``ISM_U``)
    with ``sigma_i = C_i x_i + zeta_i`` and the data-based transient function
    ``zeta_i' = -C_i (F_i Z_i(x_i) + D_i w_i)`` (eq. ``transient_new``), ``zeta_i(0) =
    -C_i x_i(0)``; the plant is the true one with its matched perturbation ``gamma_i(x, t)``.
    Held at ``dt`` (the control period is the step).

    Returns
    -------
    dict
        ``final_norm_inf``, ``V0``, ``V_final``, ``clf_bound_ok`` (``V(t) <= V(0) e^{-kappa t}
        + floor`` with the floor of :func:`ddism_lab.simulate.clf_floor` summed over the
        classes), ``max_abs_sigma_after_first_step`` and ``sigma_band`` (max over subsystems of
        ``dt |C_i B_i| (Theta_i + Gamma_i)``), ``band_ok``, ``converged``, per-class final norms,
        ``wall_s`` and a decimated trace (``t``, ``V``, ``max_abs_x`` per class).
    """
    from ddism_lab.simulate import clf_floor, draw_initial_states, sigma_band

    mixed = design.network
    if controller not in ("ism", "iss_only"):
        raise ValueError(f"controller={controller!r}; choose 'ism' or 'iss_only'")
    if not design.certificate.certified:
        raise ValueError("the mixed network is not certified; nothing to simulate")
    t_start = time.perf_counter()
    M, off = mixed.coupling_matrix()
    ism = controller == "ism"
    st = []
    band = 0.0
    floor = 0.0
    for k, (c, b) in enumerate(zip(mixed.classes, design.blocks, strict=True)):
        order = np.argsort(b.index)
        view = _ClassView(mixed, k)
        x = draw_initial_states(mixed.n_subsystems, c.n_states, x0, seed=seed)
        # draw per global index (class-independent streams need the class's own n)
        x = x[c.members]
        C = b.C[order]
        plant = Plant(c.plant)
        xs = tuple(f"x{a + 1}" for a in range(c.n_states))
        st.append(
            {
                "plant": plant,
                "f": _columns(plant._f, xs),
                "gamma": _columns(plant._gamma, xs),
                "M": _columns(c.dictionary._exprs, xs),
                "B": plant.B,
                "K": b.K[order],
                "F": b.F[order],
                "C": C,
                "Theta": b.scalars["Theta"][order],
                "P": b.P[order],
                "x": x.copy(),
                "zeta": -np.einsum("smn,sn->sm", C, x),
                "n": c.n_states,
                "S": c.members.size,
            }
        )
        if ism:
            band = max(band, float(sigma_band(view, b, control_period=dt).max()))
        floor += clf_floor(
            view, b, controller=controller, control_period=dt, factor=clf_floor_factor
        )
    kappa = float(design.certificate.kappa)

    def V() -> float:
        return float(sum(np.einsum("si,sij,sj->", s["x"], s["P"], s["x"]) for s in st))

    V0 = V()
    steps = int(np.ceil(horizon / dt - 1e-9))
    X = np.empty(int(off[-1]))
    max_sig, clf_ok, diverged = 0.0, True, False
    trace_t, trace_V = [0.0], [V0]
    trace_x = [[float(np.abs(s["x"]).max()) for s in st]]
    for step in range(steps):
        t = step * dt
        for k, s in enumerate(st):
            X[off[k] : off[k + 1]] = s["x"].ravel()
        Wall = M @ X
        for k, s in enumerate(st):
            x = s["x"]
            w = Wall[off[k] : off[k + 1]].reshape(s["S"], s["n"])
            with np.errstate(all="ignore"):
                Z = np.concatenate([x, s["M"](x)], axis=1)
                u = np.einsum("smz,sz->sm", s["K"], Z)
                if ism:
                    sig = np.einsum("smn,sn->sm", s["C"], x) + s["zeta"]
                    if step > 0:
                        max_sig = max(max_sig, float(np.abs(sig).max()))
                    nrm = np.linalg.norm(sig, axis=1, keepdims=True)
                    u = u - s["Theta"][:, None] * np.where(
                        nrm > 0, sig / np.maximum(nrm, 1e-300), 0
                    )
                    dz = -np.einsum("smn,sn->sm", s["C"], np.einsum("snz,sz->sn", s["F"], Z) + w)
                    s["zeta"] = s["zeta"] + dt * dz
                dx = s["f"](x) + (u + s["gamma"](x, t=t)) @ s["B"].T + w
                s["x"] = x + dt * dx
        if step % record_every == record_every - 1 or step == steps - 1:
            tn = (step + 1) * dt
            v = V()
            if not np.isfinite(v) or v > 1e100:
                diverged = True
                break
            clf_ok &= v <= V0 * np.exp(-kappa * tn) + floor
            trace_t.append(tn)
            trace_V.append(v)
            trace_x.append([float(np.abs(s["x"]).max()) for s in st])
    final = [float(np.abs(s["x"]).max()) for s in st]
    out = {
        "controller": controller,
        "x0_box": [-float(x0), float(x0)],
        "horizon": horizon,
        "dt": dt,
        "steps": steps,
        "kappa": kappa,
        "V0": V0,
        "V_final": trace_V[-1] if trace_V else float("nan"),
        "clf_floor": floor,
        "clf_bound_ok": bool(clf_ok and not diverged),
        "diverged": diverged,
        "final_norm_inf": max(final) if not diverged else float("inf"),
        "final_norm_inf_per_class": {c.name: v for c, v in zip(mixed.classes, final, strict=True)},
        "converged": bool(not diverged and max(final) <= converge_tol),
        "wall_s": time.perf_counter() - t_start,
        "trace": {"t": trace_t, "V": trace_V, "max_abs_x": trace_x},
    }
    if ism:
        out["max_abs_sigma_after_first_step"] = max_sig
        out["sigma_band"] = band
        out["band_ok"] = bool(max_sig <= 1.01 * band)
    return out


def mixed_figures(results: dict, class_names: list[str], out_dir, formats=("png", "pdf")) -> list:
    """V(x(t)) / V(x(0)) (log axis) and max_i |x_i(t)| per class, one figure per scenario."""
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir) / "figures"
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, r in results.items():
        tr = r.get("trace") or {}
        if not tr.get("t"):
            continue
        t = np.asarray(tr["t"])
        fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
        ax[0].semilogy(t, np.asarray(tr["V"]) / r["V0"], label="V(x(t)) / V(x(0))")
        ax[0].semilogy(t, np.exp(-r["kappa"] * t), "--", label=r"$e^{-\kappa t}$")
        ax[0].set(xlabel="t (s)", title=f"{name}: network CLF")
        ax[0].legend()
        mx = np.asarray(tr["max_abs_x"])
        for k, cname in enumerate(class_names):
            ax[1].semilogy(t, mx[:, k], label=cname)
        ax[1].set(xlabel="t (s)", ylabel=r"max$_i$ |x$_i$(t)|", title="per class")
        ax[1].legend()
        fig.tight_layout()
        for fmt in formats:
            p = out / f"mixed_{name}.{fmt}"
            fig.savefig(p, dpi=150)
            written.append(str(p))
        plt.close(fig)
    return written


# ---------------------------------------------------------------------------- run
@dataclass
class MixedRunResult:
    """What a heterogeneous run produced (see :func:`run_mixed`)."""

    metrics: dict
    design: MixedDesign
    certificate: NetworkCertificate
    network: MixedNetwork
    out_dir: Any = None


def run_mixed(cfg: Any, out_dir: Any = None) -> MixedRunResult:
    """Design and simulate a heterogeneous network; artefacts beside the composed config.

    Writes ``config.yaml``, ``design_<class>.parquet`` (one per class), ``metrics.json``,
    ``figures/mixed_<scenario>.{png,pdf}`` and ``COMPLETE`` into ``out_dir`` (when given). The simulation scenarios are ``sim.scenarios``
    (``controller``, ``x0_box``, ``horizon``) at ``sim.dt``, run when ``sim.enabled``.
    """
    from pathlib import Path

    import pyarrow.parquet as pq

    from ddism_lab import __version__
    from ddism_lab.pipeline import _write_config, design_table, write_json_atomic

    plain = to_plain(cfg)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        _write_config(out / "config.yaml", plain)
        (out / "COMPLETE").unlink(missing_ok=True)
    if (plain.get("design") or {}).get("tune_kappa"):
        raise ConfigError("design.tune_kappa is not supported with classes (tune per class)")
    mixed = build_mixed_network(plain)
    lines: list[str] = []
    design = design_mixed(mixed, log_fn=lines.append)
    summary = design.summary()
    ok = design.ok()
    first = ""
    for c, b in zip(mixed.classes, design.blocks, strict=True):
        bad = np.flatnonzero(~b.ok)
        if bad.size and not first:
            first = f"class {c.name}, subsystem {int(c.members[bad[0]])}: {b.messages[bad[0]]}"
    metrics = {
        "experiment": str(plain.get("experiment_name", "custom")),
        "version": __version__,
        "seed": int(plain.get("seed", 0)),
        "topology": mixed.interconnection.name,
        "mixed": True,
        **summary,
        "n_certified": int(ok.sum()),
        "n_failed": int((~ok).sum()),
        "failures": {
            k: sum(c["failures"].get(k, 0) for c in summary["classes"])
            for k in {f for c in summary["classes"] for f in c["failures"]}
        },
        "first_failure": first,
        "paper": {},
        "log": lines,
        "sim": None,
    }
    if out is not None:
        for c, b in zip(mixed.classes, design.blocks, strict=True):
            sub = dataclasses.replace(
                design.certificate, Xi=design.certificate.Xi[c.members[b.index]]
            )
            pq.write_table(design_table(b, sub), out / f"design_{c.name}.parquet")
    sim = dict(plain.get("sim") or {})
    if sim.get("enabled", False):
        if not design.certificate.certified:
            metrics["sim"] = {"skipped": "the network is not certified; nothing to simulate"}
        else:
            metrics["sim"] = {"scenarios": {}}
            for sc in sim.get("scenarios") or []:
                box = sc.get("x0_box", sim.get("x0_box", 1.0))
                r = simulate_mixed(
                    design,
                    controller=str(sc.get("controller", "ism")),
                    x0=float(box[1] if isinstance(box, list | tuple) else box),
                    horizon=float(sc.get("horizon", sim.get("horizon", 3.0))),
                    dt=float(sim.get("dt", 1e-4)),
                    seed=int(plain.get("seed", 0)),
                    converge_tol=float(sim.get("converge_tol", 0.05)),
                    clf_floor_factor=float(sim.get("clf_floor_factor", 2.0)),
                )
                metrics["sim"]["scenarios"][str(sc.get("name", "ism"))] = r
            if out is not None and sim.get("figures", True):
                metrics["sim"]["figures"] = mixed_figures(
                    metrics["sim"]["scenarios"],
                    [c.name for c in mixed.classes],
                    out,
                    tuple(sim.get("figure_formats") or ("png", "pdf")),
                )
    if out is not None:
        write_json_atomic(out / "metrics.json", metrics)
        (out / "COMPLETE").write_text("ok\n")
    return MixedRunResult(metrics, design, design.certificate, mixed, out)
