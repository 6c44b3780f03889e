"""The house has floors that import only downward (docs/design.md, "Floors"), one installed
import name, no import cycles, and no import hidden in a function except the commented lazy ones."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = {"amps": ROOT / "amps", "amps.commands": ROOT / "amps" / "commands", "amps.schemas": ROOT / "schemas", "amps.services": ROOT / "services",
            "amps.replay": ROOT / "replay", "amps.study": ROOT / "study"}
FLOORS = [
    ("core", {"amps", "amps.errors", "amps.ieeemath", "amps.cup", "amps.randomness", "amps.learner", "amps.shaping", "amps.teacher",
              "amps.attention", "amps.sensor", "amps.lanes", "amps.simulation", "amps.experiment", "amps.sweep",
              "amps.plots", "amps.stats", "amps.gym", "amps.progress", "amps.flags"}),
    ("schemas", {"amps.schemas", "amps.schemas.messages"}),
    ("nodes, storage, bus", {"amps.nodes", "amps.cores", "amps.topology", "amps.storage", "amps.bus", "amps.scene"}),
    ("services and replay", None),  # every module of amps.services and amps.replay
    ("study", "amps.study"),  # every module of amps.study
    ("commands", "amps.commands"),  # every module of amps.commands: one a command of the CLI
    ("cli", {"amps.cli"}),
]
THIRD_PARTY = {"zenoh": {"amps.bus", "amps.services", "amps.replay.play"}, "mcap": {"amps.storage"}}
"""Who may import Zenoh and MCAP (a module, or every module of a package)."""


def modules() -> dict[str, Path]:
    out = {}
    for pkg, folder in PACKAGES.items():
        for f in folder.glob("*.py"):
            out[pkg if f.stem == "__init__" else f"{pkg}.{f.stem}"] = f
    return out


def floor(mod: str) -> int:
    for i, (_, names) in enumerate(FLOORS):
        if names is None and mod.startswith(("amps.services", "amps.replay")):
            return i
        if isinstance(names, str) and (mod == names or mod.startswith(names + ".")):
            return i
        if names is not None and mod in names:
            return i
    raise AssertionError(f"{mod} is on no floor: add it to FLOORS in {__file__}")


def imports(path: Path) -> list[tuple[str, int, bool, str]]:
    """(imported module, line, at module level, the line's text) of every import in a file."""
    src = path.read_text()
    lines = src.splitlines()
    tree = ast.parse(src)
    top = set()  # statements at module level, also inside a module-level `if` or `try`
    for stmt in tree.body:
        top |= {id(n) for n in ast.walk(stmt)} if isinstance(stmt, (ast.If, ast.Try)) else {id(stmt)}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for n in names:
            out.append((n, node.lineno, id(node) in top, lines[node.lineno - 1]))
    return out


def project_imports(path: Path, known: set[str]) -> list[tuple[str, int, bool, str]]:
    return [(n, ln, top, text) for n, ln, top, text in imports(path) if n in known]


def test_every_module_is_on_a_floor_and_imports_only_downward():
    mods = modules()
    bad = []
    for mod, path in mods.items():
        for dep, line, _, _ in project_imports(path, set(mods)):
            if floor(dep) > floor(mod):
                bad.append(f"{mod}:{line} imports {dep} ({FLOORS[floor(dep)][0]} is above {FLOORS[floor(mod)][0]})")
            both = {mod.split(".")[1] if "." in mod else "", dep.split(".")[1] if "." in dep else ""}
            if both == {"services", "replay"}:
                bad.append(f"{mod}:{line} imports {dep}: services and replay share a floor and do not import each other")
    assert not bad, "\n".join(bad)


def test_zenoh_and_mcap_stay_where_they_belong():
    bad = []
    for mod, path in modules().items():
        for dep, line, _, _ in imports(path):
            root = dep.split(".")[0]
            if root in THIRD_PARTY and not any(mod == m or mod.startswith(m + ".") for m in THIRD_PARTY[root]):
                bad.append(f"{mod}:{line} imports {root}")
    assert not bad, "\n".join(bad)


def test_imports_inside_functions_are_commented_lazy_ones():
    bad = []
    for path in modules().values():
        for _, line, top, text in imports(path):
            if not top and "lazy" not in text:
                bad.append(f"{path.relative_to(ROOT)}:{line}: {text.strip()}")
    assert not bad, "imports inside functions without a `# lazy: why` comment:\n" + "\n".join(sorted(set(bad)))


def test_no_import_cycles():
    mods = modules()
    graph = {m: {d for d, _, top, _ in project_imports(p, set(mods)) if top and d != m} for m, p in mods.items()}
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in graph[m]:
            if state.get(d) == 1:
                raise AssertionError("import cycle: " + " -> ".join(path[path.index(d):] + [d]) if d in path else d)
            if d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m, [m])


def test_one_installed_import_name():
    """The project installs `amps` only: services/, schemas/ and replay/ are amps.services and so on."""
    import amps.replay
    import amps.schemas
    import amps.services

    assert Path(amps.services.__file__).parent == ROOT / "services"
    assert Path(amps.replay.__file__).parent == ROOT / "replay" and Path(amps.schemas.__file__).parent == ROOT / "schemas"
    for generic in ("services", "replay", "schemas"):
        out = subprocess.run([sys.executable, "-c", f"import {generic}"], cwd="/", capture_output=True, text=True)
        assert out.returncode != 0 and "ModuleNotFoundError" in out.stderr, f"`import {generic}` works outside the repo"


@pytest.mark.parametrize("command", [["experiment", "--runs", "2", "--episodes", "3", "--no-progress"], ["experiment", "--help"]])
def test_the_experiment_command_loads_neither_zenoh_nor_mcap(command):
    code = ("import sys; from amps.cli import main\n"
            f"try:\n    main({command!r})\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('zenoh', 'mcap', 'pandas', 'scipy', 'matplotlib', 'tqdm', 'minari', 'h5py', 'foxglove') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout
