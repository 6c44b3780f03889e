"""The benchmarks still run (no timing is asserted: speed is reported by bench/, never tested)."""

from __future__ import annotations

import json

from helpers import free_port

from bench.bench_bus import replot
from bench.bench_nodes import CORES, one_session
from bench.zenoh_chain import chain


def test_raw_chain_and_step_pattern_run_to_the_end():
    assert chain(200, False, free_port()) > 0
    assert chain(200, False, free_port(), "step", sink=True) > 0


def test_cores_alone_cost_something_each():
    cost = one_session(5)
    assert set(cost) == set(CORES) and all(c > 0 for c in cost.values())


def test_bus_figure_from_json(tmp_path):
    runs = {"amps up, recorder on": [600.0, 620.0], "raw 3-hop chain": [2300.0, 2400.0],
            "raw 3-hop chain, one CPU": [7000.0, 7500.0]}
    (tmp_path / "bus.json").write_text(json.dumps({"episodes": 10, "repeats": 2, "runs": runs}))
    png = replot(tmp_path / "bus.json", tmp_path / "bus.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_every_bench_script_describes_itself_in_whole_sentences():
    import subprocess
    import sys
    from pathlib import Path

    for script in sorted((Path(__file__).resolve().parent.parent / "bench").glob("*.py")):
        if script.name == "__init__.py":
            continue
        out = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        description = " ".join(out.stdout.split("\n\n")[1].split())
        assert description.endswith((".", ")")), f"{script.name}: {description!r}"


def test_the_ab_bench_links_another_tree_as_the_package(tmp_path):
    """bench/ab.py runs another commit's tree (a git worktree) as `amps`, its subpackages linked in,
    with this interpreter: here a copy of this tree's folders, importable as the package and naming
    its own files."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    from bench.ab import SUBPACKAGES, linked_tree

    root = Path(__file__).resolve().parent.parent
    tree = tmp_path / "tree"
    for d in ("amps", *SUBPACKAGES):
        shutil.copytree(root / d, tree / d, ignore=shutil.ignore_patterns("__pycache__"))
    pkg = linked_tree(tree, tmp_path / "pkg")
    out = subprocess.run([sys.executable, "-c", "import amps.engine.cores, amps.schemas.messages; print(amps.engine.cores.__file__)"],
                         capture_output=True, text=True, env={"PYTHONPATH": str(pkg)}, cwd=tmp_path)
    assert out.returncode == 0 and out.stdout.strip() == str(pkg / "amps" / "engine" / "cores.py"), out.stdout + out.stderr
