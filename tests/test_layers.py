"""The house has floors that import only downward (docs/design.md, "Floors"), one installed
import name, no import cycles, and no import hidden in a function except the commented lazy ones."""

from __future__ import annotations

import ast
import functools
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
HOMES = {"amps": ROOT / "amps", "amps.schemas": ROOT / "schemas", "amps.services": ROOT / "services",
         "amps.replay": ROOT / "replay", "amps.study": ROOT / "study"}
"""Where the package's folders are (pyproject.toml maps the four mission folders into `amps`)."""
FLOORS = {
    "amps.core": 1,      # the algorithm: the task, the learner, shaping, the oracle, attention, the step loop
    "amps.lab": 2,       # experiments in process, statistics, figures
    "amps.schemas": 2,   # the wire: every message
    "amps.engine": 3,    # the cores, the topology, storage, the bus
    "amps.services": 4,  # the processes of a session
    "amps.replay": 4,    # what is done with a recording
    "amps.study": 5,     # the user study
    "amps.cli": 6,       # the command line
}
"""The folders are the floors (docs/design.md, "Floors"): a module imports its own folder and the
floors below; two folders of one floor do not import each other. `amps/__init__.py` is the ground."""
THIRD_PARTY = {"zenoh": {"amps.engine.bus", "amps.services", "amps.replay.play"}, "mcap": {"amps.engine.storage"}}
"""Who may import Zenoh and MCAP (a module, or every module of a package)."""
STDLIB = set(sys.stdlib_module_names) | {"msgspec"}


def modules() -> dict[str, Path]:
    """Every module of the package by its name, every .py under every home folder."""
    out = {}
    for pkg, folder in HOMES.items():
        for f in folder.rglob("*.py"):
            parts = f.relative_to(folder).with_suffix("").parts
            if pkg == "amps" and parts[0] in ("schemas", "services", "replay", "study"):
                continue
            name = ".".join((pkg, *parts))
            out[name.removesuffix(".__init__")] = f
    return out


def folder(mod: str) -> str:
    """The floor folder a module is in ("amps" for the package's own __init__)."""
    for f in FLOORS:
        if mod == f or mod.startswith(f + "."):
            return f
    if mod == "amps":
        return "amps"
    raise AssertionError(f"{mod} is in no floor folder: put it in one of {', '.join(FLOORS)} ({__file__})")


def floor(mod: str) -> int:
    return FLOORS.get(folder(mod), 0)


@functools.cache
def imports(path: Path) -> list[tuple[str, int, bool, str]]:
    """(imported module, line, at module level, the line's text) of every import in a file (read once a run)."""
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


def test_every_module_is_in_a_floor_folder_and_imports_only_downward():
    """Every import, inside functions too: a lazy import is an edge like any other."""
    mods = modules()
    bad = []
    for mod, path in mods.items():
        for dep, line, _, _ in project_imports(path, set(mods)):
            a, b = folder(mod), folder(dep)
            if a == b or floor(dep) < floor(mod):
                continue
            why = "the same floor" if floor(dep) == floor(mod) else "a floor above"
            bad.append(f"{mod}:{line} imports {dep}: {b} is on {why} ({b} {floor(dep)}, {a} {floor(mod)})")
    assert not bad, "\n".join(bad)


def test_the_rule_sees_a_wrong_import():
    """The rule is not vacuous: the core importing the engine, and services importing replay, are caught."""
    assert floor("amps.engine.nodes") > floor("amps.core.tasks.cup")
    assert floor("amps.services.web") == floor("amps.replay.verify") and folder("amps.services.web") != folder("amps.replay.verify")
    with pytest.raises(AssertionError, match="in no floor folder"):
        folder("amps.nowhere")


def test_zenoh_and_mcap_stay_where_they_belong():
    bad = []
    for mod, path in modules().items():
        for dep, line, _, _ in imports(path):
            root = dep.split(".")[0]
            if root in THIRD_PARTY and not any(mod == m or mod.startswith(m + ".") for m in THIRD_PARTY[root]):
                bad.append(f"{mod}:{line} imports {root}")
    assert not bad, "\n".join(bad)


def test_imports_inside_functions_are_commented_lazy_ones_with_a_reason():
    """An import inside a function says why (`# lazy: ...`): an optional extra or a heavy
    dependency loaded only where it is used, or the CLI's dispatch. The standard library and msgspec
    load at the top, unless the comment names the start-up it saves, measured (ms)."""
    bad = []
    for path in modules().values():
        for dep, line, top, text in imports(path):
            if top:
                continue
            where = f"{path.relative_to(ROOT)}:{line}: {text.strip()}"
            if "# lazy:" not in text:
                bad.append(f"{where} (no `# lazy: why` comment)")
            elif dep.split(".")[0] in STDLIB and " ms" not in text:
                bad.append(f"{where} (the standard library and msgspec load at the top; or say the ms it saves)")
    assert not bad, "\n".join(sorted(set(bad)))


def test_no_import_cycles():
    """Among the module-level imports (those inside functions run after every module has loaded)."""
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
