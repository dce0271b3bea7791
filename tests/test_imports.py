"""No import circles in the package: the module graph of ``ddism_lab/**/*.py`` is acyclic.

The graph is read from the source (``ast``), every ``import``/``from ... import`` counted,
also those inside functions (a deferred import is still a dependency) and under
``TYPE_CHECKING``. ``from pkg import name`` is an arrow to ``pkg.name`` when that is a module,
else to ``pkg`` (its ``__init__``). A circle is reported with the arrows that close it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "ddism_lab"

#: modules whose imports this area owns (a circle that needs one of their arrows is a failure)
OWNED = {
    "ddism_lab.network",
    "ddism_lab.network_config",
    "ddism_lab.network_design",
    "ddism_lab.artefacts",
    "ddism_lab.pipeline",
    "ddism_lab.figures",
}
OWNED_PREFIXES = ("ddism_lab.topology",)

#: who is to open the circles that run through other owners' arrows (issue 12, item 6)
OTHER_OWNERS = {
    "ddism_lab.config": "the cli helper (config imports CONF_DIR from cli)",
    "ddism_lab.cli": "the cli helper (config imports CONF_DIR from cli)",
    "ddism_lab.parallel": "the cli helper (config imports CONF_DIR from cli)",
    "ddism_lab.recorders": "the sim/rec/viewer helpers (recorders.factory and the recorders)",
    "ddism_lab.simulate": "the sim helper",
}


def module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph(root: Path) -> dict[str, dict[str, list[int]]]:
    """``{module: {imported module: [line numbers]}}`` for every module under ``root``."""
    files = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    top = root.name
    graph: dict[str, dict[str, list[int]]] = {m: {} for m in files}
    for mod, path in files.items():
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    src = ".".join(base + ([node.module] if node.module else []))
                else:
                    src = node.module or ""
                subs = [f"{src}.{a.name}" for a in node.names]
                targets = [s for s in subs if s in files] or [src]
                if len(targets) < len(subs) and src in files:
                    targets.append(src)
            for t in targets:
                while t and t not in files and t.startswith(top + "."):
                    t = t.rsplit(".", 1)[0]  # `import ddism_lab.x.y` of a name: its module
                if t in files and t != mod:
                    graph[mod].setdefault(t, []).append(node.lineno)
    return graph


def circles(graph: dict[str, dict[str, list[int]]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:  # recursion depth <= number of modules (a few dozen)
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def _owned(mod: str) -> bool:
    return mod in OWNED or mod.startswith(OWNED_PREFIXES)


def describe(graph: dict, comp: list[str]) -> str:
    """The arrows inside a circle, ``a -> b (line)``."""
    inside = set(comp)
    arrows = [
        f"{a} -> {b} (line {lines[0]})"
        for a in comp
        for b, lines in sorted(graph[a].items())
        if b in inside
    ]
    return "; ".join(arrows)


def _needs_foreign_arrow(graph: dict, comp: list[str]) -> bool:
    """True when the circle disappears once the arrows out of other owners' modules go."""
    ours = {a: {b: v for b, v in graph[a].items() if b in comp} if _owned(a) else {} for a in comp}
    return not circles(ours)


GRAPH = import_graph(PACKAGE)
CIRCLES = circles(GRAPH)


def _cases():
    cases = []
    for comp in CIRCLES:
        ident = "+".join(m.removeprefix("ddism_lab.") for m in comp)
        if _needs_foreign_arrow(GRAPH, comp):
            who = sorted(
                {
                    why
                    for m in comp
                    for k, why in OTHER_OWNERS.items()
                    if m == k or m.startswith(k + ".")
                }
            ) or ["their owners"]
            mark = pytest.mark.xfail(
                strict=False,
                reason=f"a circle through modules of other owners, to be opened by {', '.join(who)}",
            )
            cases.append(pytest.param(comp, id=ident, marks=mark))
        else:
            cases.append(pytest.param(comp, id=ident))
    return cases or [pytest.param(None, id="no-circle")]


@pytest.mark.parametrize("comp", _cases())
def test_no_import_circle(comp):
    if comp is None:
        return
    pytest.fail(f"import circle {comp}: {describe(GRAPH, comp)}")


def test_the_graph_is_the_package():
    """The walker sees the package: its modules and the arrows everyone knows."""
    assert len(GRAPH) > 25 and "ddism_lab.topology.base" in GRAPH
    assert "ddism_lab.network_design" in GRAPH["ddism_lab.pipeline"]
    assert "ddism_lab.topology" in GRAPH["ddism_lab.network"]
    assert "ddism_lab.topology.base" in GRAPH["ddism_lab.topology.regular"]


def test_no_circle_runs_through_the_network_and_pipeline_arrows():
    """Every circle that remains needs an arrow out of a module of another owner."""
    for comp in CIRCLES:
        assert _needs_foreign_arrow(GRAPH, comp), describe(GRAPH, comp)


def test_the_walker_finds_a_planted_circle(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.b import f\n")
    (pkg / "b.py").write_text("def f():\n    from pkg.sub import g\n")  # a name: the __init__
    (pkg / "sub" / "__init__.py").write_text("from .c import g\n")
    (pkg / "sub" / "c.py").write_text("import pkg.a\n")
    (pkg / "d.py").write_text("from pkg import a\nimport numpy\n")
    g = import_graph(pkg)
    assert g["pkg.d"] == {"pkg.a": [1]}
    assert circles(g) == [["pkg.a", "pkg.b", "pkg.sub", "pkg.sub.c"]]
    assert "pkg.sub.c -> pkg.a (line 1)" in describe(g, circles(g)[0])


def _reach(graph: dict, start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        for w in graph[todo.pop()]:
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return seen


@pytest.mark.parametrize(
    ("source", "forbidden", "why"),
    [
        ("ddism_lab.design", ("ddism_lab.plant", "ddism_lab.data", "ddism_lab.network",
                              "ddism_lab.simulate"), "the designer never sees the plant"),
        ("ddism_lab.network", ("ddism_lab.config", "ddism_lab.pipeline", "ddism_lab.simulate"),
         "the network model sits below the settings and the stages"),
        ("ddism_lab.topology", ("ddism_lab.network", "ddism_lab.config", "ddism_lab.plant"),
         "an interconnection knows no subsystem"),
    ],
)  # fmt: skip
def test_layers_are_kept(source, forbidden, why):
    """ARCHITECTURE.md's walls, followed through every import (not only the direct ones)."""
    starts = [m for m in GRAPH if m == source or m.startswith(source + ".")]
    assert starts
    for m in starts:
        bad = sorted(
            r for r in _reach(GRAPH, m) if any(r == f or r.startswith(f + ".") for f in forbidden)
        )
        assert not bad, f"{m} reaches {bad}: {why}"
