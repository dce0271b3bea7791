"""A Foxglove layout for ``run.mcap``: the Rerun view's panels, message paths and band lines.

The shipped file ``ddism_lab/layouts/foxglove.json`` is ``foxglove_layout()`` written by
``python -m ddism_lab.recorders.foxglove_layout`` (a test checks that the two agree and that every
message path names a topic and field that :class:`~ddism_lab.recorders.mcap_recorder.McapRecorder`
writes). Import it in Foxglove with *Layouts -> Import from file*.

Tabs and panels (one column per scenario, subsystem 0 as the representative: it is always one,
``sim.representatives`` spreads them from 0 to N-1):

* **Simulation**: ``x1, x2`` of subsystem 0; ``sigma1`` with the band ``+-sigma_band`` (the
  simulator's ``max_i h |C_i B_i| (Theta_i + Gamma_i)``, streamed in the network summary);
  ``u1``; ``log10 V`` with ``log10 clf_bound`` (``V(0) e^{-kappa t} + V_floor``); ``max|sigma|``
  with the band; ``|x|``.
* **Design**: ``alpha2`` and ``Theta`` over the subsystem index, ``alpha1``, ``rho``, and ``Xi_j``
  with the reference line 0 (the small-gain condition ``Xi_j < 0``); X axis ``/design/subsystem.i``.

Foxglove's Plot panel draws a numeric path value (``"0"``) as a reference line and applies the
math modifiers ``.@negative`` and ``.@log10`` to a series.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["foxglove_layout", "layout_paths", "LAYOUT_FILE", "write_layout"]

LAYOUT_FILE = Path(__file__).resolve().parents[1] / "layouts" / "foxglove.json"
_RED, _GREY = "#ff5050", "#b4b4b4"


def _series(value: str, label: str, color: str | None = None) -> dict[str, Any]:
    s: dict[str, Any] = {
        "value": value,
        "enabled": True,
        "timestampMethod": "receiveTime",
        "label": label,
    }
    if color:
        s["color"] = color
    return s


def _plot(title: str, paths: list[dict], *, x_path: str | None = None) -> dict[str, Any]:
    cfg: dict[str, Any] = {
        "paths": paths,
        "minYValue": "",
        "maxYValue": "",
        "showLegend": True,
        "legendDisplay": "floating",
        "showPlotValuesInLegend": False,
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "isSynced": x_path is None,
        "xAxisVal": "timestamp" if x_path is None else "custom",
        "sidebarDimension": 240,
        "foxglovePanelTitle": title,
    }
    if x_path is not None:
        cfg["xAxisPath"] = {"value": x_path, "enabled": True}
    return cfg


def _stack(ids: Sequence[str], direction: str) -> Any:
    """Nest panel ids into Foxglove's binary split tree, equal shares."""
    ids = list(ids)
    if len(ids) == 1:
        return ids[0]
    return {
        "first": ids[0],
        "second": _stack(ids[1:], direction),
        "direction": direction,
        "splitPercentage": 100.0 / len(ids),
    }


def foxglove_layout(
    scenarios: Sequence[tuple[str, str]] = (("iss_only", "iss_only"), ("ism", "ism")),
    *,
    subsystem: int = 0,
    n_states: int = 2,
    n_inputs: int = 1,
) -> dict[str, Any]:
    """The layout as a dict (see the module docstring).

    Parameters
    ----------
    scenarios : sequence of (name, controller)
        One column each, in this order (the defaults of ``conf/sim/default.yaml``).
    subsystem : int
        The representative drawn.
    n_states, n_inputs : int
        Fields ``x1..``, ``sigma1..``, ``u1..`` of the state messages.

    Returns
    -------
    dict
        ``configById``, ``layout``, ``globalVariables``, ``userNodes``, ``playbackConfig``.
    """
    configs: dict[str, Any] = {}
    columns = []
    i = int(subsystem)
    for k, (name, controller) in enumerate(scenarios):
        state = f"/{name}/subsystem/{i}/state"
        net = f"/{name}/network/summary"
        ids = []

        def add(key: str, cfg: dict, ids: list[str] = ids, k: int = k) -> None:
            pid = f"Plot!{key}{k}"
            configs[pid] = cfg
            ids.append(pid)

        add("x", _plot(f"{name}: x of subsystem {i}",
                       [_series(f"{state}.x{j + 1}", f"x{j + 1}[{i}]") for j in range(n_states)]))  # fmt: skip
        if controller == "ism":
            paths = [
                _series(f"{state}.sigma{j + 1}", f"sigma{j + 1}[{i}]") for j in range(n_inputs)
            ]
            paths += [
                _series(f"{net}.sigma_band", "+band", _GREY),
                _series(f"{net}.sigma_band.@negative", "-band", _GREY),
            ]
            add("sigma", _plot(f"{name}: sigma of subsystem {i} and the band", paths))
        add("u", _plot(f"{name}: u of subsystem {i}",
                       [_series(f"{state}.u{j + 1}", f"u{j + 1}[{i}]") for j in range(n_inputs)]))  # fmt: skip
        add(
            "V",
            _plot(
                f"{name}: log10 V and the CLF bound",
                [
                    _series(f"{net}.V.@log10", "log10 V"),
                    _series(f"{net}.clf_bound.@log10", "log10(V(0) e^(-kappa t) + V_floor)", _RED),
                ],
            ),
        )
        if controller == "ism":
            add(
                "band",
                _plot(
                    f"{name}: max|sigma| (whole network) and the band",
                    [
                        _series(f"{net}.max_abs_sigma", "max|sigma|"),
                        _series(f"{net}.sigma_band", "band", _RED),
                    ],
                ),
            )
        add("norm", _plot(f"{name}: |x| (whole network)", [_series(f"{net}.norm_x", "|x|")]))
        columns.append(_stack(ids, "column"))
    design = "/design/subsystem"
    x = f"{design}.i"
    dids = []
    for key, title, paths in (
        ("a2", "alpha2 and Theta over the subsystem index",
         [_series(f"{design}.alpha2", "alpha2"), _series(f"{design}.Theta", "Theta")]),
        ("a1", "alpha1 over the subsystem index", [_series(f"{design}.alpha1", "alpha1")]),
        ("rho", "rho over the subsystem index", [_series(f"{design}.rho", "rho")]),
        ("xi", "Xi_j over the subsystem index (small gain: all < 0)",
         [_series(f"{design}.Xi", "Xi_j"), _series("0", "0", _RED)]),
    ):  # fmt: skip
        pid = f"Plot!design{key}"
        configs[pid] = _plot(title, paths, x_path=x)
        dids.append(pid)
    configs["RawMessages!network"] = {
        "topicPath": "/design/network",
        "diffTopicPath": "",
        "diffMethod": "custom",
        "diffEnabled": False,
        "showFullMessageForDiff": False,
        "autoExpandMode": "auto",
        "foxglovePanelTitle": "network certificate",
    }
    design_tree = {
        "first": _stack(dids, "column"),
        "second": "RawMessages!network",
        "direction": "row",
        "splitPercentage": 70.0,
    }
    configs["Tab!ddism"] = {
        "activeTabIdx": 0,
        "tabs": [
            {"title": "Simulation", "layout": _stack(columns, "row")},
            {"title": "Design", "layout": design_tree},
        ],
    }
    return {
        "configById": configs,
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": "Tab!ddism",
    }


def layout_paths(layout: dict[str, Any]) -> list[str]:
    """Every message path of the layout's panels (reference lines left out).

    >>> sorted(set(p.split(".")[0] for p in layout_paths(foxglove_layout())))[:2]
    ['/design/network', '/design/subsystem']
    """
    out = []
    for cfg in layout["configById"].values():
        for p in cfg.get("paths", []):
            try:
                float(p["value"])
            except ValueError:
                out.append(p["value"])
        if "xAxisPath" in cfg:
            out.append(cfg["xAxisPath"]["value"])
        if "topicPath" in cfg:
            out.append(cfg["topicPath"])
    return out


def write_layout(path: str | Path = LAYOUT_FILE) -> Path:
    """Write :func:`foxglove_layout` as JSON (the shipped file by default)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(foxglove_layout(), indent=2) + "\n")
    return p


if __name__ == "__main__":
    print(write_layout())
