"""The package's layers: no import cycle in nlvrl, and the modules promised to need no
Mitsuba (reading experiment results, the light tree's numpy build) import none.

``import nlvrl`` itself selects a Mitsuba variant and registers the plugins,
so the Mitsuba-free checks run in a subprocess in which stand-ins replace the
packages above the modules checked: what is imported then is what those
modules import themselves.
"""
import ast
import json
import pathlib
import subprocess
import sys
import textwrap

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "nlvrl"

IMPORT_UNDER_STAND_INS = textwrap.dedent("""
    import json, pathlib, sys, types
    root = pathlib.Path(sys.argv[1])
    for package in sys.argv[2].split(","):
        stand_in = types.ModuleType(package)
        stand_in.__path__ = [str(root.joinpath(*package.split(".")))]
        sys.modules[package] = stand_in
    for module in sys.argv[3].split(","):
        __import__(module)
    print(json.dumps(sorted(name for name in ("drjit", "mitsuba") if name in sys.modules)))
""")


def jit_libraries_imported(modules, stand_ins=("nlvrl",)):
    """Which of drjit and mitsuba importing ``modules`` pulls in, below stand-ins for ``stand_ins``."""
    result = subprocess.run([sys.executable, "-c", IMPORT_UNDER_STAND_INS, str(ROOT), ",".join(stand_ins),
                             ",".join(modules)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.splitlines()[-1])


def test_reading_experiment_results_imports_no_mitsuba():
    assert jit_libraries_imported(["nlvrl.experiments.store", "nlvrl.experiments.charts"]) == []


def test_the_light_tree_build_imports_no_mitsuba():
    assert jit_libraries_imported(["nlvrl.tree.build", "nlvrl.luminance"], ("nlvrl", "nlvrl.tree")) == []


def test_the_stand_ins_hide_nothing_a_module_imports():
    assert jit_libraries_imported(["nlvrl.experiments.runner"]) == ["drjit", "mitsuba"]


def module_name(path):
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def nlvrl_imports(path, modules):
    """The nlvrl modules that the module at ``path`` imports, at any depth of its code.

    ``from package import name`` depends on the submodule ``name`` when there is
    one, else on the package.
    """
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            found |= {f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                      for alias in node.names}
    return found & modules - {name}


def import_cycle(graph):
    """One cycle of the directed graph ``{node: successors}`` as a list of nodes, or None."""
    state = {}   # node -> "open" while on the depth-first path, "done" after

    def visit(node, path):
        state[node] = "open"
        for successor in sorted(graph[node]):
            if state.get(successor) == "open":
                return path[path.index(successor):] + [successor]
            if successor not in state:
                cycle = visit(successor, path + [successor])
                if cycle:
                    return cycle
        state[node] = "done"
        return None

    for node in sorted(graph):
        if node not in state:
            cycle = visit(node, [node])
            if cycle:
                return cycle
    return None


def test_nlvrl_has_no_import_cycle():
    paths = sorted(PACKAGE.rglob("*.py"))
    modules = {module_name(path) for path in paths}
    graph = {module_name(path): nlvrl_imports(path, modules) for path in paths}
    assert graph["nlvrl.tree.lightcuts"] >= {"nlvrl.tree.heap", "nlvrl.luminance"}   # the reader sees imports
    cycle = import_cycle(graph)
    assert cycle is None, " -> ".join(cycle)


def test_the_cycle_finder_finds_a_cycle():
    assert import_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert import_cycle({"a": {"b"}, "b": set()}) is None
