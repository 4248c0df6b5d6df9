"""The import graph points one way: the measuring path never imports the simulator, io and geometry do not
import the trackers, and no module reaches itself through imports (issue 16, item 3).  Read from the source
with ast: every import, at any depth."""

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "optivib"
# where the simulator may be used: itself, the planning/evaluation tools, the demo
MAY_IMPORT_SYNTH = ("synth/", "evaluate/", "report/_demo")


def _import_statements(path: Path):
    """``(module, names)`` of every import in ``path``, at any depth: ``import m`` gives ``(m, ())``,
    ``from m import a, b`` gives ``(m, ("a", "b"))`` with relative modules resolved against its package."""
    pkg = ["optivib", *path.relative_to(SRC).with_suffix("").parts[:-1]]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from ((a.name, ()) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = pkg[: len(pkg) - node.level + 1] if node.level else []
            yield ".".join([*base, node.module] if node.module else base), tuple(a.name for a in node.names)


def _imports(path: Path) -> set[str]:
    """Absolute module names ``path`` imports (relative imports resolved against its package)."""
    out = set()
    for mod, names in _import_statements(path):
        out.add(mod)
        out.update(f"{mod}.{a}" for a in names)
    return out


def _violations(allowed, target: str, *, only=None) -> list[str]:
    """Modules (outside ``allowed``, inside ``only`` when given) that import ``target`` or its submodules."""
    bad = []
    for p in SRC.rglob("*.py"):
        rel = p.relative_to(SRC).as_posix()
        if rel.startswith(allowed) or (only and not rel.startswith(only)):
            continue
        hits = sorted(m for m in _imports(p) if m == target or m.startswith(target + "."))
        if hits:
            bad.append(f"{rel}: {', '.join(hits)}")
    return bad


def test_the_measuring_path_does_not_import_the_simulator():
    assert not (bad := _violations(MAY_IMPORT_SYNTH, "optivib.synth")), bad


def test_io_and_geometry_do_not_import_the_trackers():
    assert not (bad := _violations((), "optivib.track", only=("io/", "geometry/"))), bad


def test_the_resolver_sees_relative_imports():
    """The test above can fail: a relative import two levels up resolves to the absolute name."""
    got = _imports(SRC / "track" / "_checkerboard.py")
    assert "optivib._profile.pixel_profile" in got and "optivib._errors" in got


def test_the_demo_modules_do_not_import_each_other_both_ways():
    a = any(m.startswith("optivib.report._demo_sensors") for m in _imports(SRC / "report" / "_demo.py"))
    b = any(m == "optivib.report._demo" or m.startswith("optivib.report._demo.")
            for m in _imports(SRC / "report" / "_demo_sensors.py"))
    assert not (a and b)


def test_the_station_client_does_not_import_its_simulator():
    assert not (bad := _violations(("totalstation/_simulator", "totalstation/__init__"),
                                   "optivib.totalstation._simulator", only=("totalstation/",))), bad


def test_figures_come_from_report():
    """Only report/ draws: the CLI and the measuring modules hand data to report's plot functions."""
    assert not (bad := _violations(("report/",), "matplotlib.pyplot")), bad
    assert not (bad := _violations(("report/",), "matplotlib.figure")), bad


def _module_graph() -> dict[str, set[str]]:
    """``module -> modules it imports`` (any depth; ``from P import m`` is an arrow to the submodule ``P.m``
    when there is one, else to ``P``)."""
    def name(p: Path) -> str:
        parts = ["optivib", *p.relative_to(SRC).with_suffix("").parts]
        return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)

    files = {name(p): p for p in SRC.rglob("*.py")}
    graph = {}
    for mod, p in files.items():
        out = set()
        for target, names in _import_statements(p):
            subs = {f"{target}.{a}" for a in names} & files.keys()
            out.update(subs or {target})
        graph[mod] = (out & files.keys()) - {mod}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index, low, on, stack, comps = {}, {}, set(), [], []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    comps.append(sorted(comp))
    return comps


def test_no_import_cycles():
    """No module reaches itself through imports, lazy ones included (issue 16: no cycle in the import graph)."""
    assert _cycles(_module_graph()) == []
    # the check sees a cycle where there is one
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
