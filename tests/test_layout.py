"""The package layout as the data flow (DESIGN §2): no import circles, no bpy outside blender_jobs/.

The import graph is read from the source with ``ast`` (nothing is imported), counting every
import statement wherever it sits (module level, inside functions, under TYPE_CHECKING), so a
circle hidden in a function-local import is found too.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from conftest import REPO

PACKAGE = REPO / "nerfpose"
BLENDER_ONLY = {"bpy", "bmesh", "mathutils", "gpu", "bpy_extras"}
# What each stage may import from the rest of nerfpose (itself always allowed), from the
# __init__ docstrings: the arrows of the data flow, never backwards. A stage's cli.py is the
# user-facing glue of its verbs and may also draw with viz; viz itself is only checked for circles.
PURE_HELPERS = {"geometry", "assets", "formats"}
MAY_IMPORT = {
    "geometry": set(),
    "assets": {"geometry"},
    "formats": {"geometry"},
    "spec": PURE_HELPERS,
    "farm": PURE_HELPERS | {"spec"},
}
CLI_MAY_ALSO_IMPORT = {"viz"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports_of(name: str, path: Path, known: dict[str, Path]) -> tuple[set[str], set[str]]:
    """(nerfpose modules ``name`` imports, top-level names of everything it imports)."""
    is_package = path.name == "__init__.py"
    package = name if is_package else name.rsplit(".", 1)[0]
    inside, top = set(), set()

    def add(target: str) -> None:
        top.add(target.split(".")[0])
        # the longest known module the dotted name starts with ("nerfpose.spec.manifest.Manifest" -> the module)
        parts = target.split(".")
        for n in range(len(parts), 0, -1):
            candidate = ".".join(parts[:n])
            if candidate in known:
                if candidate != name:
                    inside.add(candidate)
                return

    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                origin = ".".join(base + ([node.module] if node.module else []))
            else:
                origin = node.module
            for alias in node.names:  # "from . import errors" names a submodule; "from .x import f", an attribute
                add(f"{origin}.{alias.name}")
    return inside, top


def import_graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    known = modules()
    graph, tops = {}, {}
    for name, path in known.items():
        graph[name], tops[name] = imports_of(name, path, known)
    return graph, tops


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle as a path (first module repeated at the end), or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 finished
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state:
                found = visit(m)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state:
            found = visit(n)
            if found:
                return found
    return None


def stage(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and (PACKAGE / parts[1]).is_dir()) else None


def test_the_graph_reader_sees_known_edges():
    # Guards the reader itself: a reader that found no edges would pass every check below.
    graph, tops = import_graph()
    assert "nerfpose.spec.manifest" in graph["nerfpose.spec.resolve"]
    assert {"nerfpose.farm.plan_capture", "nerfpose.farm.plan_scenes"} <= graph["nerfpose.farm.plan"]
    assert "nerfpose.eval.errors" in graph["nerfpose.eval.evaluate"]  # "from . import errors as E"
    assert "numpy" in tops["nerfpose.farm.plan_capture"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_circle_in_nerfpose():
    graph, _ = import_graph()
    cycle = find_cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_no_module_outside_blender_jobs_imports_bpy():
    _, tops = import_graph()
    offenders = {m: sorted(t & BLENDER_ONLY) for m, t in tops.items() if t & BLENDER_ONLY}
    assert not offenders, f"Blender modules imported outside blender_jobs/: {offenders}"
    for path in sorted((REPO / "tests").glob("*.py")) + sorted((REPO / "benchmarks").glob("*.py")):
        _, top = imports_of(path.stem, path, {})
        assert not top & BLENDER_ONLY, f"{path.relative_to(REPO)} imports {sorted(top & BLENDER_ONLY)} (only blender_jobs/ may)"


def test_stages_import_only_upstream():
    graph, _ = import_graph()
    wrong = []
    for module, targets in graph.items():
        src = stage(module)
        if src not in MAY_IMPORT:
            continue
        allowed = MAY_IMPORT[src] | (CLI_MAY_ALSO_IMPORT if module.endswith(".cli") else set())
        for t in sorted(targets):
            dst = stage(t)
            if dst is not None and dst != src and dst not in allowed:
                wrong.append(f"{module} -> {t}")
    assert not wrong, "imports against the data flow (see the packages' __init__ docstrings): " + ", ".join(wrong)


def test_each_package_says_what_it_holds_and_may_import():
    for init in sorted(PACKAGE.glob("*/__init__.py")):
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc, f"{init.relative_to(REPO)}: no docstring"
    for name in ("spec", "farm", "viz"):
        doc = ast.get_docstring(ast.parse((PACKAGE / name / "__init__.py").read_text()))
        assert "May import" in doc, f"nerfpose/{name}/__init__.py: the docstring does not say what it may import"
    loose = sorted(p.name for p in PACKAGE.glob("*.py") if p.name not in ("__init__.py", "cli.py"))
    assert not loose, f"loose modules beside the packages: {loose}"


def test_building_the_cli_parser_imports_no_torch_or_bpy():
    # every `nerfpose ...` call builds the whole parser: a heavy import there slows every verb
    # (a build that should refuse at the lock reached it seconds late once torch was imported here)
    code = ("import sys, nerfpose.cli as c; c.make_parser(); "
            "print(sorted(m for m in ('torch', 'torchvision', 'bpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out
