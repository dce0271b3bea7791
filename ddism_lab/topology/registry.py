"""The registry of topology names and :func:`build_topology` (the ``topology`` config group)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from ddism_lab.topology.base import Interconnection, TopologyError, _check_float, _check_int
from ddism_lab.topology.edge_list import from_edge_list
from ddism_lab.topology.random_graphs import erdos_renyi, small_world
from ddism_lab.topology.regular import binary_tree, fully_connected, grid, line, ring, star

__all__ = ["TOPOLOGIES", "build_topology"]


# ----------------------------------------------------------------------------------------------
# Registry
# ----------------------------------------------------------------------------------------------

TOPOLOGIES: tuple[str, ...] = (
    "fully_connected",
    "ring",
    "line",
    "star",
    "binary_tree",
    "grid",
    "torus",
    "erdos_renyi",
    "small_world",
    "edge_list",
)

_ALLOWED_PARAMS: dict[str, tuple[str, ...]] = {
    "fully_connected": (),
    "ring": (),
    "line": (),
    "star": (),
    "binary_tree": (),
    "grid": ("rows", "cols", "periodic"),
    "torus": ("rows", "cols"),
    "erdos_renyi": ("p", "mean_degree", "seed", "directed"),
    "small_world": ("k", "beta", "seed"),
    "edge_list": ("path",),
}


def _grid_shape(n: int, rows: Any, cols: Any) -> tuple[int, int]:
    if rows is None and cols is None:
        side = math.isqrt(n)
        if side * side != n:
            raise TopologyError(
                f"topology.rows/topology.cols: N = {n} is not a perfect square; "
                "give rows and cols with rows * cols = N"
            )
        return side, side
    if rows is None or cols is None:
        given_key, given = ("topology.rows", rows) if cols is None else ("topology.cols", cols)
        g = _check_int(given, given_key, 1)
        if n % g:
            raise TopologyError(f"{given_key} = {g} does not divide topology.n_subsystems = {n}")
        return (g, n // g) if cols is None else (n // g, g)
    nr = _check_int(rows, "topology.rows", 1)
    nc = _check_int(cols, "topology.cols", 1)
    if nr * nc != n:
        raise TopologyError(
            f"topology.rows * topology.cols = {nr} * {nc} = {nr * nc} must equal "
            f"topology.n_subsystems = {n}"
        )
    return nr, nc


def build_topology(
    name: str, n_subsystems: int | None, weight: float | None, **params: Any
) -> Interconnection:
    """Build a topology by name (the ``topology`` config group).

    Parameters
    ----------
    name : str
        One of :data:`TOPOLOGIES` (case-insensitive; ``-`` and spaces count as ``_``).
    n_subsystems : int or None
        ``N``; must match ``rows * cols`` for grids. May be ``None`` for ``edge_list``
        (inferred from the file).
    weight : float or None
        Uniform weight; for ``edge_list`` it is the default weight of rows without one and
        may be ``None``.
    **params
        ``grid``: ``rows``, ``cols`` (either, both or none: square ``N``), ``periodic``;
        ``torus``: ``rows``, ``cols``; ``erdos_renyi``: ``p`` or ``mean_degree``
        (``p = mean_degree / (N - 1)``), ``seed`` (default 0), ``directed`` (default True);
        ``small_world``: ``k``, ``beta``, ``seed`` (default 0); ``edge_list``: ``path``.

    Returns
    -------
    Interconnection

    Raises
    ------
    TopologyError
        Unknown name (listing the known ones), unknown or missing parameters, or invalid
        values, naming the parameter (``topology.n_subsystems``, ``topology.p``, ...).

    Examples
    --------
    >>> build_topology("binary_tree", 7, 0.01).senders(6)[0]
    array([2])
    >>> build_topology("torus", 9, 1.0).in_degree().tolist()
    [4, 4, 4, 4, 4, 4, 4, 4, 4]
    >>> build_topology("hypercube", 8, 1.0)
    Traceback (most recent call last):
        ...
    ddism_lab.topology.TopologyError: unknown topology.name 'hypercube'; known: fully_connected, \
ring, line, star, binary_tree, grid, torus, erdos_renyi, small_world, edge_list
    """
    if not isinstance(name, str):
        raise TopologyError(f"topology.name must be a string, got {name!r}")
    key = name.strip().lower().replace("-", "_").replace(" ", "_")
    if key not in TOPOLOGIES:
        raise TopologyError(f"unknown topology.name {name!r}; known: {', '.join(TOPOLOGIES)}")
    allowed = _ALLOWED_PARAMS[key]
    extra = sorted(set(params) - set(allowed))
    if extra:
        accepted = ", ".join(f"topology.{p}" for p in allowed) or "none"
        raise TopologyError(
            f"unknown parameter(s) {', '.join('topology.' + e for e in extra)} "
            f"for topology {key!r}; accepted: {accepted}"
        )

    if key == "edge_list":
        if params.get("path") is None:
            raise TopologyError("topology.path is required for edge_list")
        return from_edge_list(params["path"], n_subsystems, default_weight=weight)

    n = _check_int(n_subsystems, "topology.n_subsystems", 1)
    if weight is None:
        raise TopologyError(f"topology.weight is required for {key}")
    if key in ("fully_connected", "ring", "line", "star", "binary_tree"):
        simple: dict[str, Callable[[int, float], Interconnection]] = {
            "fully_connected": fully_connected,
            "ring": ring,
            "line": line,
            "star": star,
            "binary_tree": binary_tree,
        }
        return simple[key](n, weight)
    if key in ("grid", "torus"):
        nr, nc = _grid_shape(n, params.get("rows"), params.get("cols"))
        periodic = True if key == "torus" else params.get("periodic", False)
        return grid(nr, nc, weight, periodic=periodic)
    seed = params.get("seed", 0)
    if key == "erdos_renyi":
        p, mean_degree = params.get("p"), params.get("mean_degree")
        if (p is None) == (mean_degree is None):
            raise TopologyError(
                "erdos_renyi needs exactly one of topology.p and topology.mean_degree"
            )
        if mean_degree is not None:
            md = _check_float(mean_degree, "topology.mean_degree")
            if md < 0 or (n > 1 and md > n - 1):
                raise TopologyError(
                    f"topology.mean_degree must lie in [0, N - 1 = {n - 1}], got {mean_degree!r}"
                )
            p = md / (n - 1) if n > 1 else 0.0
        return erdos_renyi(n, p, weight, seed=seed, directed=params.get("directed", True))
    # small_world
    for req in ("k", "beta"):
        if params.get(req) is None:
            raise TopologyError(f"topology.{req} is required for small_world")
    return small_world(n, params["k"], params["beta"], weight, seed=seed)
