"""Euler simulation of a network of several subsystem classes (plain numpy, the reference).

The homogeneous network runs on the fused kernel of :mod:`ddism_lab.simulate`; a network of
several classes runs here, vectorised per class with one sparse product for the coupling
(:meth:`ddism_lab.network.Network.coupling_matrix`): no per-subsystem Python loop. It streams
no chunks to the recorders; its figures are :func:`ddism_lab.figures.class_figures`.
"""

from __future__ import annotations

import time

import numpy as np

from ddism_lab.expressions import Expression, compile_expressions
from ddism_lab.network_design import NetworkDesign

__all__ = ["simulate_classes"]


def _batch(exprs: tuple[Expression, ...], variables: tuple[str, ...]):
    """``(X (S, n), t) -> (S, len(exprs))`` from the expressions' validated numpy source.

    One generated function evaluates every column (the expressions' argument checks cost
    more than the arithmetic for a few dozen subsystems per step).
    """
    body = ", ".join(e.to_source("np") for e in exprs)
    src = f"def _f({', '.join(variables)}):\n    return ({body},)\n"
    ns: dict = {"np": np}
    exec(compile(src, "<simulate_classes>", "exec"), ns)  # noqa: S102 - validated trees only
    fn = ns["_f"]
    n = sum(v.startswith("x") for v in variables)

    def evaluate(X: np.ndarray, t: float = 0.0) -> np.ndarray:
        args = [X[:, k] for k in range(n)] + ([t] if len(variables) > n else [])
        out = np.empty((X.shape[0], len(exprs)))
        for j, col in enumerate(fn(*args)):
            out[:, j] = col
        return out

    return evaluate


def simulate_classes(
    design: NetworkDesign,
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
        ``wall_s``, a decimated trace (``t``, ``V``, ``max_abs_x`` per class) and ``status``
        (``ok``, ``band_exceeded`` or ``diverged``) with its ``message``, as the fused
        kernel's scenarios report them.
    """
    from ddism_lab.simulate import clf_floor, draw_initial_states, sigma_band

    network = design.network
    if controller not in ("ism", "iss_only"):
        raise ValueError(f"controller={controller!r}; choose 'ism' or 'iss_only'")
    if not design.certificate.certified:
        raise ValueError("the network is not certified; nothing to simulate")
    t_start = time.perf_counter()
    M, off = network.coupling_matrix()
    ism = controller == "ism"
    st = []
    band = 0.0
    floor = 0.0
    for k, (c, b) in enumerate(zip(network.classes, design.blocks, strict=True)):
        order = np.argsort(b.index)
        view = network.class_view(k)
        x = draw_initial_states(network.n_subsystems, c.n_states, x0, seed=seed)
        # draw per global index (class-independent streams need the class's own n)
        x = x[c.members]
        C = b.C[order]
        xs = tuple(f"x{a + 1}" for a in range(c.n_states))
        nonlinear = _batch(c.dictionary.expressions, xs)
        st.append(
            {
                "f": _batch(tuple(compile_expressions(c.plant.f, xs, key="plant.f")), xs),
                "gamma": _batch(
                    tuple(compile_expressions(c.plant.gamma, (*xs, "t"), key="plant.gamma")),
                    (*xs, "t"),
                ),
                "M": nonlinear,
                "B": np.asarray(c.plant.B, float),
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
                dx = s["f"](x) + (u + s["gamma"](x, t)) @ s["B"].T + w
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
        "final_norm_inf_per_class": {
            c.name: v for c, v in zip(network.classes, final, strict=True)
        },
        "converged": bool(not diverged and max(final) <= converge_tol),
        "wall_s": time.perf_counter() - t_start,
        "trace": {"t": trace_t, "V": trace_V, "max_abs_x": trace_x},
    }
    status, message = "ok", ""
    if ism:
        out["max_abs_sigma"] = max_sig
        out["max_abs_sigma_after_first_step"] = max_sig
        out["sigma_band"] = band
        out["band_ok"] = bool(max_sig <= 1.01 * band)
        if not out["band_ok"]:
            status = "band_exceeded"
            message = (
                f"max |sigma| = {max_sig:.4g} after the first step exceeds the quasi-sliding "
                f"band {band:.4g}"
            )
    if diverged:
        status = "diverged"
        message = "the state became NaN/inf or exceeded 1e100; try a smaller sim.dt or x0_box"
    out["status"], out["message"] = status, message
    return out
