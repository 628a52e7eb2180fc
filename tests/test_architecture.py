"""The package's shape: data flows one way through the pipeline's stages.

Every module belongs to a stage (:data:`STAGES`, in pipeline order) and every folder below
the root is one stage (its modules share it); a module may import only modules of its own
stage or of earlier ones, the imports between modules have no cycle, no module imports
another of usdrad's inside a function (a late import dodging a cycle) except where a rule
below asks for it, pxr is imported in the three USD rooms alone (:data:`PXR_ROOMS`: reading
a stage on the floor of reading, writing a bake, reading it back), and no two modules share
a name (:data:`SHARED_NAMES` excepted). A new module must be given its stage here.

The command line (``usdrad.cli``) imports the work of a subcommand only when that command
runs, in the subcommand's ``load()`` (the dispatcher calls it under
:func:`usdrad.errors.starting`): importing ``usdrad.cli`` and building its parser
(``usdrad --help``, ``--version``) imports neither pxr nor numba nor Embree. The package's
``__init__`` loads ``usdrad.bake`` on first use of the attribute for the same reason.

Every import is seen: ``import`` statements anywhere, and ``importlib.import_module`` /
``__import__`` calls, whose module must be a string literal (one the walk cannot read is a
failure). Every package ``pyproject.toml`` ships is scanned, ``schemas/`` (``usdrad.schemas``)
included. ``test_the_checker_*`` feed the checker synthetic modules and mutated tables, one
per hole it closes, so that it keeps failing where it says it guards.
"""

from __future__ import annotations

import ast
import functools
import os
import subprocess
import sys
import textwrap
import tomllib

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROOT = os.path.join(REPO, "usdrad")
#: The root package: a key of :data:`STAGES` for itself only, never a prefix of others.
TOP = "usdrad"

#: Pipeline order: module or package -> stage. A key names a module, or a package and every
#: module below it; the longest key that matches decides. ``"usdrad"`` is the root
#: package's ``__init__`` alone, so a new module without a row of its own fails. A folder
#: is one stage: a row for a module inside a package of another stage is a failure.
STAGES = {
    "usdrad.version": 0, "usdrad.errors": 0, "usdrad.color": 0, "usdrad.scene": 0,
    "usdrad.settings": 0, "usdrad.files": 0,
    "usdrad.schemas": 0,                 # package data: the RadiosityAPI schema
    "usdrad.sampling": 1, "usdrad.texture": 1,
    "usdrad.surface": 1,                 # curved patches: subdivision, implicit prims
    "usdrad.usd": 2,                     # reading: stage -> Scene
    "usdrad.mesh": 3,
    "usdrad.trace": 4,
    "usdrad.bases": 5,
    "usdrad.methods": 6,
    "usdrad.refine": 7,
    "usdrad.plan": 8,
    "usdrad.writer": 9,                  # writing: the bake layer, its preview, the wrapper
    "usdrad.bake": 10,
    "usdrad.distributed": 11,
    "usdrad.bakelayer": 12,              # reading back: bake layers -> numpy
    "usdrad.render": 13, "usdrad.report": 13, "usdrad.bakeinfo": 13,
    "usdrad.cli": 14, "usdrad.__main__": 14, "usdrad": 14,
}

#: The USD rooms, the only modules that import pxr: reading a stage, writing a bake, reading
#: a bake back (a key names a module or a package and everything below it).
PXR_ROOMS = ("usdrad.usd", "usdrad.writer", "usdrad.bakelayer")
#: Module names that more than one module may carry: the ones Python gives their meaning
#: (``python -m usdrad`` and ``python -m usdrad.cli`` each need a ``__main__``); a name
#: listed here that is no longer shared fails.
SHARED_NAMES = ("__init__", "__main__")
#: Modules where a late import of usdrad code is the rule, not a dodge (see the docstring).
LATE_ALLOWED = ("usdrad.cli", TOP)
#: Libraries whose import takes seconds: none of them for ``usdrad --help``.
HEAVY = ("pxr", "numba", "embreex")


# ------------------------------------------------------------------------------ the checker

def package_dirs(pyproject: str = os.path.join(REPO, "pyproject.toml")) -> dict[str, str]:
    """Package name -> its folder, for every package pyproject.toml ships (``package-dir``
    maps ``usdrad.schemas`` to ``schemas/``)."""
    tool = tomllib.load(open(pyproject, "rb"))["tool"]["setuptools"]
    moved = tool.get("package-dir", {})
    return {p: os.path.join(REPO, moved.get(p, p.replace(".", os.sep)))
            for p in tool["packages"]}


def discover(packages: dict[str, str]) -> dict[str, str]:
    """Module name -> file, for every ``.py`` file in the packages (``{name: folder}``) and
    their subfolders; a package is named by its ``__init__``."""
    out = {}
    for name, folder in packages.items():
        for root, subs, files in os.walk(folder):
            subs[:] = [s for s in subs if s != "__pycache__" and not s.startswith(".")]
            for f in files:
                if f.endswith(".py"):
                    rel = os.path.relpath(os.path.join(root, f), folder)[:-3]
                    mod = ".".join([name, *rel.split(os.sep)]).removesuffix(".__init__")
                    out[mod] = os.path.join(root, f)
    return out


def stage(module: str, table: dict[str, int] = STAGES) -> int | None:
    """The module's stage: the longest key equal to it or a package above it (the root
    package is never a prefix); None when no key matches."""
    keys = [k for k in table if module == k or (k != TOP and module.startswith(k + "."))]
    return table[max(keys, key=len)] if keys else None


def _literal(node) -> str | None:
    return node.value if isinstance(node, ast.Constant) and isinstance(node.value, str) else None


def _is_import_call(node: ast.Call, aliases: set[str]) -> bool:
    """``importlib.import_module(...)``, ``import_module(...)`` (however bound),
    ``__import__(...)``, ``importlib.__import__(...)``."""
    f = node.func
    if isinstance(f, ast.Name):
        return f.id in aliases or f.id == "__import__"
    return isinstance(f, ast.Attribute) and f.attr in ("import_module", "__import__") and \
        isinstance(f.value, ast.Name) and f.value.id == "importlib"


def _resolve(name: str, level: int, package: str) -> str:
    """An import's absolute name from ``level`` leading dots inside ``package``."""
    if not level:
        return name
    parts = package.split(".")
    base = parts[: len(parts) - level + 1]
    return ".".join(base + ([name] if name else []))


@functools.cache
def _parse(source: str) -> ast.Module:
    return ast.parse(source)


@functools.cache
def imports(module: str, source: str, is_package: bool) -> tuple:
    """Every import in ``source`` as ``(absolute name, imported names, line, late)``:
    ``import a.b`` gives ``("a.b", (), ...)``, ``from a import b, c`` gives ``("a", ("b", "c"),
    ...)``, an import call with a literal name gives its (resolved) name; one whose name is
    not a literal gives ``(None, (), line, late)``. ``late``: inside a function."""
    return tuple(_imports(module, _parse(source), is_package))


def _imports(module: str, tree: ast.Module, is_package: bool):
    package = module if is_package else module.rpartition(".")[0]
    nested = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            nested |= {id(n) for n in ast.walk(node) if n is not node}
    aliases = {a.asname or a.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
               and node.module == "importlib" for a in node.names if a.name == "import_module"}
    for node in ast.walk(tree):
        late = id(node) in nested
        if isinstance(node, ast.ImportFrom):
            yield (_resolve(node.module or "", node.level, package),
                   tuple(a.name for a in node.names), node.lineno, late)
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, (), node.lineno, late
        elif isinstance(node, ast.Call) and _is_import_call(node, aliases) and node.args:
            name = _literal(node.args[0])
            if name is None:
                yield None, (), node.lineno, late
                continue
            level = len(name) - len(name.lstrip("."))
            anchor = node.args[1] if len(node.args) > 1 else next(
                (k.value for k in node.keywords if k.arg == "package"), None)
            where = package if level and (anchor is None or _literal(anchor) is None) else \
                _literal(anchor) or package
            yield _resolve(name[level:], level, where), (), node.lineno, late


def edges(module: str, source: str, is_package: bool, known) -> list[tuple[str, bool, int]]:
    """``(target module, late, line)`` for every import of a module in ``known``: ``from a
    import b`` is an edge to ``a.b`` where that is a module, else to ``a``."""
    out = []
    for name, names, line, late in imports(module, source, is_package):
        if name is None:
            continue
        targets = [f"{name}.{n}" if f"{name}.{n}" in known else name for n in names] or [name]
        out += [(t, late, line) for t in targets if t in known]
    return out


def problems(sources: dict[str, tuple[str, bool]], table: dict[str, int] = STAGES,
             late_allowed=LATE_ALLOWED, pxr_rooms=PXR_ROOMS,
             shared_names=SHARED_NAMES) -> list[str]:
    """Every breach of the rules among ``sources`` (``{module: (source, is_package)}``),
    one line each: a module without a stage, a table row naming no module, a folder of more
    than one stage, two modules of one name (``shared_names`` excepted), an import the walk
    cannot follow, an arrow back up the pipeline, a late import outside ``late_allowed``, a
    late import in the CLI outside a ``load()``, pxr outside the USD rooms
    (``pxr_rooms``), an import cycle."""
    out = [f"{m} has no stage in tests/test_architecture.py" for m in sources
           if stage(m, table) is None]
    out += [f"STAGES row {k!r} names no module" for k in table
            if not any(m == k or m.startswith(k + ".") for m in sources)]
    out += mixed_folders(sources, table)
    out += [f"modules {', '.join(ms)} share the name {n!r}"
            for n, ms in shared(sources).items() if n not in shared_names]
    graph: dict[str, set[str]] = {m: set() for m in sources}
    for m, (src, is_pkg) in sources.items():
        for name, _, line, _ in imports(m, src, is_pkg):
            if name is None:
                out.append(f"{m}:{line} imports a module whose name is not a string literal")
            elif name.split(".")[0] == "pxr" and stage(m, dict.fromkeys(pxr_rooms, 0)) is None:
                out.append(f"{m}:{line} imports pxr outside the USD rooms")
        for t, late, line in edges(m, src, is_pkg, sources):
            if t == m:
                continue
            graph[m].add(t)
            s, u = stage(m, table), stage(t, table)
            if s is not None and u is not None and u > s:
                out.append(f"{m} (stage {s}) imports {t} (stage {u})")
            if late and stage(m, dict.fromkeys(late_allowed, 0)) is None:
                out.append(f"{m}:{line} imports {t} inside a function")
        out += _cli_late_outside_load(m, src, is_pkg, sources)
    cycle = find_cycle(graph)
    if cycle:
        out.append("import cycle: " + " -> ".join(cycle))
    return out


def folders(sources) -> list[str]:
    """Every package below the root (a folder of the source tree)."""
    return [m for m, (_, is_pkg) in sources.items() if is_pkg and m != TOP]


def mixed_folders(sources, table: dict[str, int] = STAGES) -> list[str]:
    """A line for each folder whose modules are of more than one stage."""
    out = []
    for f in folders(sources):
        got = {stage(m, table) for m in sources if m == f or m.startswith(f + ".")}
        if len(got) > 1:
            got = sorted(got, key=lambda x: (x is None, x or 0))
            out.append(f"folder {f} holds stages {got}: a folder is one stage")
    return out


def shared(sources) -> dict[str, list[str]]:
    """Module name (the file's, ``__init__`` for a package) -> the modules that carry it,
    for the names more than one module carries."""
    by: dict[str, list[str]] = {}
    for m, (_, is_pkg) in sources.items():
        by.setdefault("__init__" if is_pkg else m.rpartition(".")[2], []).append(m)
    return {n: sorted(ms) for n, ms in sorted(by.items()) if len(ms) > 1}


def _cli_late_outside_load(module, source, is_package, known) -> list[str]:
    """The CLI's late imports of usdrad code belong in a function named ``load`` (run under
    ``starting()`` before the command's signal handlers)."""
    if not (module == "usdrad.cli" or module.startswith("usdrad.cli.")):
        return []
    loads = set()
    for node in ast.walk(_parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.name == "load":
            loads |= {getattr(n, "lineno", None) for n in ast.walk(node)}
    return [f"{module}:{line} imports {t} late outside load()"
            for t, late, line in edges(module, source, is_package, known)
            if late and line not in loads]


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (``[a, b, ..., a]``), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                return stack[stack.index(t):] + [t]
            if t not in state and (found := visit(t)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def read_sources(modules: dict[str, str]) -> dict[str, tuple[str, bool]]:
    return {m: (open(p).read(), p.endswith("__init__.py")) for m, p in modules.items()}


MODULES = discover(package_dirs())
SOURCES = read_sources(MODULES)
GRAPH = {m: sorted({t for t, _, _ in edges(m, *SOURCES[m], SOURCES) if t != m}) for m in SOURCES}


def heavy_imports(code: str) -> list[str]:
    """The :data:`HEAVY` libraries in ``sys.modules`` after running ``code`` in a fresh
    interpreter that imports this worktree's usdrad."""
    probe = code + "\nimport sys\nprint('heavy:', *sorted({m.split('.')[0] for m in sys.modules}" \
        f" & set({HEAVY!r})))"
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                       timeout=120, env=env, cwd=REPO)
    assert r.returncode == 0, r.stderr
    return r.stdout.splitlines()[-1].split()[1:]


# -------------------------------------------------------------------------- the package

def test_every_module_has_a_stage():
    missing = [m for m in MODULES if stage(m) is None]
    assert not missing, missing


def test_every_stage_row_names_a_module():
    stale = [k for k in STAGES if not any(m == k or m.startswith(k + ".") for m in MODULES)]
    assert not stale, stale


def test_every_shipped_package_is_scanned():
    """schemas/ ships as usdrad.schemas and is read like the rest."""
    assert MODULES["usdrad.schemas"] == os.path.join(REPO, "schemas", "__init__.py")
    assert {p for p in package_dirs()} <= set(MODULES)


def test_each_folder_is_one_stage():
    assert mixed_folders(SOURCES) == []
    assert set(folders(SOURCES)) >= {"usdrad.usd", "usdrad.writer", "usdrad.render",
                                     "usdrad.cli", "usdrad.schemas"}


def test_the_usd_rooms_are_the_stages_of_reading_writing_and_reading_back():
    """pxr's three rooms: the stage reader on the floor of reading (right after the
    foundation, sampling and curved patches it fills), the writer after the plan and before
    the bake that calls it, the bake-layer reader after the bake, under its consumers."""
    reading, writing, back = (stage(r) for r in PXR_ROOMS)
    below_reading = {stage(m) for m in MODULES if stage(m) < reading}
    assert below_reading == set(range(reading)) and reading == 2
    assert reading < stage("usdrad.mesh") < stage("usdrad.plan") < writing < \
        stage("usdrad.bake") < back < stage("usdrad.render") == stage("usdrad.report") == \
        stage("usdrad.bakeinfo") < stage("usdrad.cli")
    importers = {m for m in MODULES if any(n and n.split(".")[0] == "pxr"
                                          for n, *_ in imports(m, *SOURCES[m]))}
    for room in PXR_ROOMS:     # every room imports pxr, and only the rooms do
        assert any(m == room or m.startswith(room + ".") for m in importers), room
    assert all(stage(m, dict.fromkeys(PXR_ROOMS, 0)) is not None for m in importers)


def test_no_two_modules_share_a_name():
    """``usd/lights`` and ``trace/lights``, ``cli/render`` and ``render``: a reader had to
    ask which. The names :data:`SHARED_NAMES` allows are still shared (else drop them)."""
    found = shared(SOURCES)
    assert set(found) <= set(SHARED_NAMES), {n: found[n] for n in found if n not in SHARED_NAMES}
    assert set(SHARED_NAMES) <= set(found), set(SHARED_NAMES) - set(found)


def test_imports_never_run_back_up_the_pipeline():
    back = [f"{m} (stage {stage(m)}) imports {t} (stage {stage(t)})"
            for m, targets in GRAPH.items() for t in targets if stage(t) > stage(m)]
    assert not back, "\n".join(back)


def test_the_import_graph_has_no_cycle():
    cycle = find_cycle({m: set(ts) for m, ts in GRAPH.items()})
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_no_late_import_of_usdrad_modules():
    late = [p for p in _real() if "inside a function" in p or "outside load()" in p]
    assert not late, "\n".join(late)


def test_every_import_can_be_followed():
    blind = [p for p in _real() if "not a string literal" in p]
    assert not blind, blind


def test_pxr_stays_in_the_usd_rooms():
    outside = [p for p in _real() if "pxr outside" in p]
    assert not outside, outside


def test_no_rule_is_broken():
    assert sorted(_real()) == []


def test_the_checks_catch_what_they_look_for():
    """The stage table and the walk see real edges: bake imports methods, nothing imports cli."""
    assert "usdrad.methods" in GRAPH["usdrad.bake"]
    assert stage("usdrad.usd.read") < stage("usdrad.mesh") < stage("usdrad.writer.layer")
    assert not any("usdrad.cli" in t for m, ts in GRAPH.items() if not m.startswith("usdrad.cli")
                   and m not in ("usdrad.__main__",) for t in ts)


@pytest.mark.parametrize("code", [
    "import usdrad.cli",
    "import usdrad.cli as c; c.build_parser()",
    "import usdrad.cli as c\ntry:\n    c.main(['--version'])\nexcept SystemExit:\n    pass",
    "import usdrad; usdrad.BakeSettings(samples=4); usdrad.UsdradError; usdrad.__version__",
])
def test_the_command_line_imports_its_work_when_it_runs(code):
    """``usdrad --help`` and ``--version`` took 2.3 s for numba and pxr (benchmarks/
    cli_startup.py times it): the CLI module and its parser import neither."""
    assert heavy_imports(code) == []


def test_the_api_still_loads_the_bake_on_use():
    """``usdrad.bake`` is the function, also after something imported the module
    ``usdrad.bake`` (which binds the submodule on its package)."""
    code = ("import usdrad, usdrad.report, usdrad.bake as b\n"
            "assert callable(usdrad.bake) and usdrad.bake.__module__ == 'usdrad.bake', usdrad.bake\n"
            "assert usdrad.BakeResult.__name__ == 'BakeResult'\n"
            "assert b is usdrad.bake and hasattr(usdrad, '__version__')\n"
            "import sys; assert sys.modules['usdrad.bake'].bake is usdrad.bake")
    assert set(heavy_imports(code)) == set(HEAVY)


# ---------------------------------------------------- the checker, on synthetic inputs

def _scratch(modules: dict[str, str]) -> dict[str, tuple[str, bool]]:
    """The real package's sources with ``modules`` (name -> source) added or replaced; a
    replaced module keeps its kind (package or not), a new one is a plain module."""
    out = dict(SOURCES)
    for name, src in modules.items():
        out[name] = (textwrap.dedent(src), SOURCES.get(name, ("", False))[1])
    return out


@functools.cache
def _real() -> frozenset[str]:
    return frozenset(problems(SOURCES))


def _new(found: list[str]) -> list[str]:
    """The problems that the scratch modules add to the real package's."""
    return [p for p in found if p not in _real()]


def test_the_checker_finds_a_new_module_without_a_stage():
    """The root row ``"usdrad"`` used to be a prefix of every module: none ever lacked one."""
    assert stage("usdrad.scratch") is None
    assert stage("usdrad.cli.scratch") == 14 and stage("usdrad") == 14
    found = _new(problems(_scratch({"usdrad.scratch": "import os\n"})))
    assert found == ["usdrad.scratch has no stage in tests/test_architecture.py"]


def test_the_checker_finds_a_stale_row_and_a_missing_one():
    table = {k: v for k, v in STAGES.items() if k != "usdrad.trace"}
    table["usdrad.gone"] = 3
    found = problems(SOURCES, table)
    assert "STAGES row 'usdrad.gone' names no module" in found
    assert "usdrad.trace.engine has no stage in tests/test_architecture.py" in found


def test_the_checker_finds_a_mutated_stage_order():
    """trace moved after methods: every methods -> trace import is then an arrow back up."""
    found = problems(SOURCES, dict(STAGES, **{"usdrad.trace": 7}))
    assert "usdrad.methods.pathtrace (stage 6) imports usdrad.trace (stage 7)" in found


@pytest.mark.parametrize("src", [
    "import importlib\nimportlib.import_module('usdrad.cli')\n",
    "import importlib\nimportlib.import_module('.cli', 'usdrad')\n",
    "import importlib\nimportlib.import_module('.cli', package=__package__)\n",
    "from importlib import import_module as im\n\ndef f():\n    return im('.cli.bake_command', 'usdrad')\n",
    "__import__('usdrad.cli')\n",
])
def test_the_checker_sees_imports_through_importlib(src):
    """``importlib.import_module('usdrad.cli')`` in the bake: invisible to the old walk."""
    found = _new(problems(_scratch({"usdrad.bake": SOURCES["usdrad.bake"][0] + src})))
    assert any(p.startswith("usdrad.bake (stage 10) imports usdrad.cli") for p in found), found


def test_the_checker_refuses_an_import_it_cannot_read():
    src = SOURCES["usdrad.bake"][0] + "import importlib\nNAME = 'usdrad.cli'\n" \
        "importlib.import_module(NAME)\n"
    found = _new(problems(_scratch({"usdrad.bake": src})))
    assert len(found) == 1 and found[0].endswith("imports a module whose name is not a string "
                                                 "literal"), found


def test_the_checker_finds_pxr_through_importlib_and_in_schemas():
    found = _new(problems(_scratch({
        "usdrad.color": SOURCES["usdrad.color"][0] + "import importlib\n"
        "importlib.import_module('pxr.Usd')\n",
        "usdrad.schemas": '"""the schema"""\nfrom pxr import Plug\n'})))
    assert [p.split(":")[0] for p in found] == ["usdrad.color", "usdrad.schemas"], found
    assert all(p.endswith("imports pxr outside the USD rooms") for p in found)


def test_the_checker_finds_pxr_outside_the_rooms_and_allows_it_inside():
    found = _new(problems(_scratch({
        "usdrad.render.display": SOURCES["usdrad.render.display"][0] + "from pxr import Usd\n",
        "usdrad.writer.layer": SOURCES["usdrad.writer.layer"][0] + "from pxr import Usd\n",
        "usdrad.bakelayer": SOURCES["usdrad.bakelayer"][0] + "from pxr import Usd\n"})))
    assert len(found) == 1 and found[0].startswith("usdrad.render.display:") and \
        found[0].endswith("imports pxr outside the USD rooms"), found
    narrow = _new(problems(SOURCES, pxr_rooms=("usdrad.usd",)))   # the old rule
    assert sorted(narrow) == sorted(
        f"{m}:{line} imports pxr outside the USD rooms" for m in SOURCES
        if m.startswith(("usdrad.writer", "usdrad.bakelayer"))
        for n, _, line, _ in imports(m, *SOURCES[m]) if n and n.split(".")[0] == "pxr")
    assert len(narrow) == 6, narrow     # the writer (resample excepted) and bakelayer


def test_the_checker_finds_the_old_usd_folder():
    """A bake-layer reader back inside usd/ (as ``usd/bakelayer`` was): with usd/'s stage it
    imports upwards (mesh, bases, plan); given its own stage there, usd/ is a folder of two
    stages."""
    old = "from .. import mesh\nfrom ..bases import nodal_field\nfrom ..plan import BakePlan\n"
    sources = _scratch({"usdrad.usd.read_back": old})
    assert _new(problems(sources)) == [
        "usdrad.usd.read_back (stage 2) imports usdrad.mesh (stage 3)",
        "usdrad.usd.read_back (stage 2) imports usdrad.bases (stage 5)",
        "usdrad.usd.read_back (stage 2) imports usdrad.plan (stage 8)"]
    found = _new(problems(sources, dict(STAGES, **{"usdrad.usd.read_back": 12})))
    assert found == ["folder usdrad.usd holds stages [2, 12]: a folder is one stage"], found


def test_the_checker_finds_a_folder_of_two_stages():
    found = problems(SOURCES, dict(STAGES, **{"usdrad.render.raster": 9}))
    assert "folder usdrad.render holds stages [9, 13]: a folder is one stage" in found


def test_the_checker_finds_two_modules_of_one_name():
    found = _new(problems(_scratch({"usdrad.render.layer": "import os\n"})))
    assert found == ["modules usdrad.render.layer, usdrad.writer.layer share the name 'layer'"]
    assert "modules usdrad.__main__, usdrad.cli.__main__ share the name '__main__'" in \
        problems(SOURCES, shared_names=())


def test_the_checker_scans_schemas():
    """schemas/ (usdrad.schemas) importing the pipeline is an arrow back up."""
    found = _new(problems(_scratch({"usdrad.schemas": "from ..usd import read\n"})))
    assert found == ["usdrad.schemas (stage 0) imports usdrad.usd.read (stage 2)"]


def test_the_checker_finds_late_imports_and_cycles():
    found = _new(problems(_scratch({
        "usdrad.color": SOURCES["usdrad.color"][0] + "\n\ndef f():\n    from . import errors\n",
        "usdrad.errors": SOURCES["usdrad.errors"][0] + "\nfrom . import color\n"})))
    assert any(p.startswith("usdrad.color:") and p.endswith("imports usdrad.errors inside a "
                                                           "function") for p in found), found
    assert any(p.startswith("import cycle: ") and "usdrad.color" in p and "usdrad.errors" in p
               for p in found), found


def test_the_checker_keeps_the_clis_late_imports_in_load():
    ok = "def load():\n    from ..bake import bake\n    return bake\n"
    bad = "def run(args):\n    from ..bake import bake\n    return bake\n"
    assert _new(problems(_scratch({"usdrad.cli.scratch": ok}))) == []
    assert _new(problems(_scratch({"usdrad.cli.scratch": bad}))) == \
        ["usdrad.cli.scratch:2 imports usdrad.bake late outside load()"]


def test_the_heavy_import_probe_sees_them():
    assert heavy_imports("import usdrad.cli\nfrom pxr import Sdf\nimport numba") == \
        ["numba", "pxr"]
