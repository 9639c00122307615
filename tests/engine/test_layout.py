"""The house rules, read from the source: every import in the project (at module level and
inside functions), resolved to the module it names, must keep
- the wings apart: a wing (terrain_fmu, robot_fmu, controller) imports no other wing and no
  orchestrator; fmu_common imports no wing and no orchestrator;
- the orchestrator's layers: api -> app -> studies, interop -> runs -> engine or reference ->
  wings, packaging used below app only by engine and runs; the api (orchestrator/api.py, the
  top) may import every layer and nothing imports it, nothing but the api imports app; the
  engine and packaging import no wing (the co-simulation algorithm knows nothing about hoppers);
- no cycle between modules.
The checker itself is tested on small made-up trees, so a rule that cannot fail is caught."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("terrain_fmu", "robot_fmu", "controller", "fmu_common", "orchestrator")
WINGS = ("terrain_fmu", "robot_fmu", "controller")
LAYERS = ("engine", "packaging", "reference", "runs", "studies", "interop", "app", "api")
"""The orchestrator's sub-packages, and "api": the module orchestrator/api.py, the top layer."""
ALLOWED = {   # orchestrator layer -> the orchestrator layers it may import
    "api": {"api", "app", "studies", "interop", "runs", "engine", "reference", "packaging"},
    "app": {"app", "studies", "interop", "runs", "engine", "reference", "packaging"},
    "studies": {"studies", "runs", "engine", "reference", "packaging"},
    "interop": {"interop", "runs", "engine", "reference", "packaging"},
    "runs": {"runs", "engine", "reference", "packaging"},
    "engine": {"engine", "packaging"},
    "reference": {"reference"},
    "packaging": {"packaging"},
}
LEAVES = {"orchestrator", "orchestrator.paths", "orchestrator.files"}   # the package, its leaf modules of paths and files


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports_of(path: Path, root: Path, modules: set[str]) -> list[tuple[str, int]]:
    """(imported project module, line) for every import statement anywhere in the file;
    `from package import name` counts as the submodule when there is one."""
    name = module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = ["%s.%s" % (mod, a.name) if "%s.%s" % (mod, a.name) in modules else mod for a in node.names]
            if mod.split(".")[0] in PACKAGES and mod not in modules:
                out.append(("<missing>" + mod, node.lineno))
        else:
            continue
        for t in [t for t in targets if isinstance(node, ast.Import)]:
            if t.split(".")[0] in PACKAGES and t not in modules:
                out.append(("<missing>" + t, node.lineno))
        for t in targets:
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.append((t, node.lineno))
    return out


def graph(root: Path, packages=PACKAGES) -> dict[str, list[tuple[str, int]]]:
    files = [p for pkg in packages for p in sorted((root / pkg).rglob("*.py"))]
    modules = {module_name(p, root) for p in files}
    return {module_name(p, root): imports_of(p, root, modules) for p in files}


def _layer(module: str) -> str | None:
    """The layer of a module: its orchestrator sub-package, "api" for orchestrator.api, None
    for anything else."""
    parts = module.split(".")
    return parts[1] if parts[0] == "orchestrator" and len(parts) > 1 and parts[1] in LAYERS else None


def violations(g: dict) -> list[str]:
    out = []
    for mod, deps in g.items():
        top = mod.split(".")[0]
        for dep, line in deps:
            dtop = dep.split(".")[0]
            where = "%s:%d imports %s" % (mod, line, dep)
            if dep.startswith("<missing>"):
                out.append("%s:%d imports %s: no such module" % (mod, line, dep[len("<missing>"):]))
            elif top in WINGS and dtop != top and dtop != "fmu_common":
                out.append(where + ": a wing imports only itself and fmu_common")
            elif top == "fmu_common" and dtop != "fmu_common":
                out.append(where + ": fmu_common imports no wing and no orchestrator")
            elif _layer(mod) in ("engine", "packaging") and dtop in WINGS:
                out.append(where + ": the engine and packaging know nothing about hoppers (no wing)")
            elif top == "orchestrator" and dtop == "orchestrator" and dep not in LEAVES:
                src, dst = _layer(mod), _layer(dep)
                if src is None:
                    out.append(where + ": only the sub-packages and paths.py import the layers")
                elif dst is None or dst not in ALLOWED[src]:
                    out.append(where + ": %s may import only %s" % (src, ", ".join(sorted(ALLOWED[src]))))
    return out


def cycles(g: dict) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w, _ in g.get(v, ()):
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

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_project_keeps_its_walls_and_layers_and_has_no_import_cycle():
    g = graph(ROOT)
    assert len(g) > 40 and "orchestrator.runs.wiring" in g, "the checker sees the project"
    assert any(d == "orchestrator.engine.fmu" for d, _ in g["orchestrator.runs.wiring"])
    assert violations(g) == []
    assert cycles(g) == []
    for leaf in LEAVES - {"orchestrator"}:
        assert g[leaf] == [], "%s is a leaf: it imports nothing of the project" % leaf
    assert _layer("orchestrator.api") == "api" and "orchestrator.api" in g, "the api is a layer the checker sees"
    assert {_layer(d) for d, _ in g["orchestrator.api"]} >= {"app", "studies", "runs"}


def _tree(tmp_path, files: dict) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir(exist_ok=True)
        (tmp_path / pkg / "__init__.py").touch()
    return tmp_path


@pytest.mark.parametrize("files, expected", [
    ({"terrain_fmu/law.py": "from robot_fmu import dynamics\n", "robot_fmu/dynamics.py": ""}, "a wing imports only"),
    ({"controller/xmp.py": "def f():\n    from orchestrator.runs import spec\n",
      "orchestrator/runs/__init__.py": "", "orchestrator/runs/spec.py": ""}, "a wing imports only"),
    ({"orchestrator/engine/__init__.py": "", "orchestrator/runs/__init__.py": "",
      "orchestrator/engine/master.py": "from ..runs import spec\n", "orchestrator/runs/spec.py": ""}, "engine may import"),
    ({"orchestrator/engine/__init__.py": "", "orchestrator/engine/m.py": "import terrain_fmu\n"}, "know nothing"),
    ({"orchestrator/runs/__init__.py": "", "orchestrator/app/__init__.py": "",
      "orchestrator/runs/x.py": "def f():\n    from ..app import cli\n", "orchestrator/app/cli.py": ""}, "runs may import"),
    ({"orchestrator/studies/__init__.py": "", "orchestrator/interop/__init__.py": "",
      "orchestrator/studies/s.py": "from orchestrator.interop import ssp\n", "orchestrator/interop/ssp.py": ""},
     "studies may import"),
    ({"orchestrator/app/__init__.py": "", "orchestrator/api.py": "",
      "orchestrator/app/cli.py": "from .. import api\n"}, "app may import"),
    ({"orchestrator/runs/__init__.py": "", "orchestrator/api.py": "",
      "orchestrator/runs/x.py": "def f():\n    from orchestrator.api import run\n"}, "runs may import"),
    ({"orchestrator/api.py": "", "orchestrator/__init__.py": "from . import api\n"}, "only the sub-packages"),
    ({"orchestrator/api.py": "import controller.xmp\nfrom .app import cli\n", "controller/xmp.py": "",
      "orchestrator/app/__init__.py": "", "orchestrator/app/cli.py": "import orchestrator.api\n"}, "app may import"),
])
def test_the_checker_catches_each_broken_rule(tmp_path, files, expected):
    found = violations(graph(_tree(tmp_path, files)))
    assert found and expected in found[0]


def test_the_checker_catches_an_import_of_a_module_that_does_not_exist(tmp_path):
    root = _tree(tmp_path, {"orchestrator/app/__init__.py": "",
                            "orchestrator/app/cli.py": "def main():\n    from .build import BuildError\n"})
    assert violations(graph(root)) == ["orchestrator.app.cli:2 imports orchestrator.app.build: no such module"]


def test_the_api_may_import_every_layer(tmp_path):
    files = {"orchestrator/api.py": "".join("from .%s import m%d\n" % (pkg, k) for k, pkg in enumerate(LAYERS[:-1]))
             + "import controller.xmp\nfrom . import paths\n", "orchestrator/paths.py": "", "controller/xmp.py": ""}
    for k, pkg in enumerate(LAYERS[:-1]):
        files["orchestrator/%s/__init__.py" % pkg] = ""
        files["orchestrator/%s/m%d.py" % (pkg, k)] = ""
    g = graph(_tree(tmp_path, files))
    assert len(g["orchestrator.api"]) == len(LAYERS) + 1
    assert violations(g) == []


def test_the_checker_finds_a_cycle_through_an_import_inside_a_function(tmp_path):
    root = _tree(tmp_path, {"orchestrator/runs/__init__.py": "",
                            "orchestrator/runs/a.py": "from . import b\n",
                            "orchestrator/runs/b.py": "def late():\n    from .a import x\n"})
    assert cycles(graph(root)) == [["orchestrator.runs.a", "orchestrator.runs.b"]]
    assert violations(graph(root)) == []
