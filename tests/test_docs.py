"""The documentation: the site builds in strict mode (a broken link, a page outside the nav, a
missing image fails it), its flag reference is every flag of every command, and the README stays
short and its file map true."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from amps.cli import COMMANDS, build_parser
from amps.cli.reference import reference

ROOT = Path(__file__).resolve().parent.parent


def test_the_site_builds_in_strict_mode_with_the_generated_flag_reference(tmp_path):
    site = tmp_path / "site"
    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)], cwd=ROOT,
                         capture_output=True, text=True, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"}, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    flags = (site / "flags" / "index.html").read_text()
    for name in ("experiment", "up", "replay verify", "study serve", "service learner"):
        assert f"amps {name}" in flags, name
    for page in ("experiments", "system", "deploying", "web-teacher", "study", "recordings", "lanes", "noisy-attention",
                 "design", "testing", "benchmarks", "verification"):
        assert (site / page / "index.html").is_file(), page


def test_the_flag_reference_holds_every_flag_of_every_command():
    text = reference()
    for name, (module, _) in COMMANDS.items():
        if module is None:
            continue
        _, parsers = build_parser(name)
        for p in parsers.values():
            for a in p._actions:
                for flag in a.option_strings:
                    if flag not in ("-h", "--help"):
                        assert f"`{flag}" in text or f", {flag}" in text, (name, flag)


def test_the_readme_is_short_and_its_file_map_is_true():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 300
    tree = readme.split("## The house", 1)[1].split("```")[1]
    stack: list[tuple[int, str]] = []
    named = []
    for line in tree.splitlines():
        m = re.match(r"^( *)([\w.-]+/)", line)
        if not m:
            continue
        depth = len(m.group(1))
        stack = [(d, p) for d, p in stack if d < depth]
        path = "".join(p for _, p in stack) + m.group(2)
        stack.append((depth, m.group(2)))
        named.append(path)
        for other in re.findall(r"(?<=\s)([\w/]+/)(?=\s)", line[m.end():]):  # two folders on one line: "bench/  tests/"
            named.append("".join(p for _, p in stack[:-1]) + other)
    assert len(named) > 8, named
    missing = [p for p in named if not (ROOT / p).is_dir()]
    assert not missing, missing
    for f in re.findall(r"\b([a-z_]+\.py)\b", tree):  # every file it names is where the map says, somewhere
        assert list(ROOT.glob(f"**/{f}")), f


def test_the_verification_table_names_every_field_of_every_message():
    """docs/verification.md says, for every field of every bus message (and of the header), whether
    verify re-derives it, cross-checks it, takes it as recorded or leaves it (and why): a field
    added to a message and not listed there fails this."""
    from amps.schemas.messages import MESSAGE_TYPES, Header

    rows = re.findall(r"^\| ([^|]+?) \| ([^|]+?) \| ([^|]+?) \|$", (ROOT / "docs" / "verification.md").read_text(), re.M)
    said = {(m, f): how for m, f, how in rows if m != "message" and not m.startswith("---")}
    want = {("(every message)", f"header.{f}") for f in Header.__struct_fields__}
    want |= {(t.__name__, f) for t in MESSAGE_TYPES for f in t.__struct_fields__ if f != "header"}
    assert set(said) == want, (sorted(want - set(said)), sorted(set(said) - want))
    kinds = ("re-derived", "cross-checked", "as recorded", "not checked")
    assert all(how.startswith(kinds) for how in said.values()), [k for k, how in said.items() if not how.startswith(kinds)]
