"""The package's shape: data flows one way through the pipeline's stages.

Every module belongs to a stage (:data:`STAGES`, in pipeline order); a module may import
only modules of its own stage or of earlier ones, the imports between modules have no cycle,
no module imports another of usdrad's inside a function (a late import dodging a cycle), and
pxr is imported in ``usdrad.usd`` alone. A new module must be given its stage here.
"""

from __future__ import annotations

import ast
import os

import pytest

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "usdrad")

#: Pipeline order: name prefix -> stage (the longest matching prefix decides).
STAGES = {
    "usdrad.version": 0, "usdrad.errors": 0, "usdrad.color": 0, "usdrad.scene": 0,
    "usdrad.settings": 0, "usdrad.files": 0,
    "usdrad.sampling": 1, "usdrad.texture": 1,
    "usdrad.surface": 1,                 # curved patches: subdivision, implicit prims
    "usdrad.usd": 2,                     # reading: stage -> Scene
    "usdrad.mesh": 3,
    "usdrad.trace": 4,
    "usdrad.bases": 5,
    "usdrad.methods": 6,
    "usdrad.refine": 7,
    "usdrad.plan": 8,
    "usdrad.usd.write": 9, "usdrad.usd.preview": 9, "usdrad.usd.validate": 9,
    "usdrad.usd.compose": 9, "usdrad.usd.textured_preview": 9,
    "usdrad.usd.resample": 9,
    "usdrad.bake": 10,
    "usdrad.distributed": 11,
    "usdrad.usd.bakelayer": 12,          # reading bakes back
    "usdrad.render": 13, "usdrad.report": 13, "usdrad.bakeinfo": 13,
    "usdrad.cli": 14, "usdrad.__main__": 14, "usdrad": 14,
}


def _modules() -> dict[str, str]:
    out = {}
    for root, _, files in os.walk(ROOT):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(root, f)
                rel = os.path.relpath(path, os.path.dirname(ROOT))[:-3].replace(os.sep, ".")
                out[rel.removesuffix(".__init__")] = path
    return out


MODULES = _modules()


def stage(module: str) -> int:
    best = max((p for p in STAGES if module == p or module.startswith(p + ".")), key=len,
               default=None)
    assert best is not None, f"{module} has no stage in tests/test_architecture.py"
    return STAGES[best]


def _imports(module: str, path: str):
    """(target module, imported inside a function, line) for every import of usdrad code."""
    tree = ast.parse(open(path).read())
    package = module if path.endswith("__init__.py") else module.rsplit(".", 1)[0]
    nested = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            nested |= {id(n) for n in ast.walk(node) if n is not node}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            for alias in node.names:
                target = f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base
                if target in MODULES:
                    yield target, id(node) in nested, node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in MODULES:
                    yield alias.name, id(node) in nested, node.lineno


GRAPH = {m: sorted({t for t, _, _ in _imports(m, p) if t != m}) for m, p in MODULES.items()}


def test_every_module_has_a_stage():
    for m in MODULES:
        stage(m)


def test_imports_never_run_back_up_the_pipeline():
    back = [f"{m} (stage {stage(m)}) imports {t} (stage {stage(t)})"
            for m, targets in GRAPH.items() for t in targets if stage(t) > stage(m)]
    assert not back, "\n".join(back)


def test_the_import_graph_has_no_cycle():
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in GRAPH[m]:
            if state.get(t) == 1:
                pytest.fail("import cycle: " + " -> ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)


def test_no_late_import_of_usdrad_modules():
    late = [f"{m}:{line} imports {t} inside a function"
            for m, p in MODULES.items() for t, inside, line in _imports(m, p) if inside]
    assert not late, "\n".join(late)


def test_pxr_stays_in_the_usd_package():
    outside = []
    for m, p in MODULES.items():
        if m == "usdrad.usd" or m.startswith("usdrad.usd."):
            continue
        for node in ast.walk(ast.parse(open(p).read())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            outside += [f"{m}:{node.lineno}" for n in names if n.split(".")[0] == "pxr"]
    assert not outside, outside


def test_the_checks_catch_what_they_look_for():
    """The stage table and the walk see real edges: bake imports methods, nothing imports cli."""
    assert "usdrad.methods" in GRAPH["usdrad.bake"]
    assert stage("usdrad.usd.read") < stage("usdrad.mesh") < stage("usdrad.usd.write")
    assert not any("usdrad.cli" in t for m, ts in GRAPH.items() if not m.startswith("usdrad.cli")
                   and m not in ("usdrad.__main__",) for t in ts)
