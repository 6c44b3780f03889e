"""Property-based (Hypothesis, derandomized: the same examples on every run and machine, so CI cannot
find by chance what the last run did not): every numeric flag of `amps up`, `amps experiment` and a service,
given NaN, an infinity, a negative, a huge or a wrong-typed value, is refused in one line with exit
code 2 before anything starts or is written; and a config is equal to itself through every entry
(flags, a service's command line, a recording's JSON)."""

from __future__ import annotations

import contextlib
import io
import math
import os

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from amps import cli
from amps.schemas.messages import SessionConfig

pytestmark = pytest.mark.unit

NOT_NUMBERS = ["nan", "NaN", "inf", "-inf", "Infinity", "abc", "", " ", "1,5", "0x10", "1e", "--", "5%", "None", "[1]", "1 2"]
CONFIG_FIELDS = {f.name for f in msgspec.structs.fields(SessionConfig)}


def numeric_flags(command: str) -> dict[str, str]:
    """--flag -> dest of every numeric option of `amps COMMAND` (those whose value is one number)."""
    parser, parsers = cli.build_parser(command)
    out = {}
    for a in parsers[command]._actions:
        if a.option_strings and a.nargs is None and a.type is not None and a.choices is None and a.dest != "schedule":
            try:
                a.type("1")
            except Exception:  # noqa: BLE001 - not a number's type (an endpoint, a list)
                continue
            try:
                a.type("abc")
                continue  # takes text: a name, a file, a schedule
            except Exception:  # noqa: BLE001 - a number's (or a switch's) type refuses it
                out[a.option_strings[0]] = a.dest
    return out


def bad_values(dest: str) -> st.SearchStrategy[str]:
    """Values no numeric setting takes: NaN, infinities, negatives, text that is no number; huge
    ones for the session's settings (each has an upper limit)."""
    negative = st.one_of(st.integers(max_value=-1), st.floats(max_value=-1e-300, allow_nan=False, allow_infinity=False))
    huge = st.one_of(st.integers(min_value=2**63), st.floats(min_value=1e200, allow_infinity=False))
    values = [st.sampled_from(NOT_NUMBERS), negative.map(repr)]
    if dest in CONFIG_FIELDS:
        values.append(huge.map(repr))
    return st.one_of(values)


NEEDS = {"false_negative": ["--attention", "noisy"], "false_positive": ["--attention", "noisy"], "latency": ["--attention", "noisy"],
         "flicker": ["--attention", "noisy"], "feedback_window": ["--teacher", "web"], "step_delay": ["--teacher", "web"],
         "idle_after": ["--attention", "page", "--teacher", "web"], "web_port": ["--teacher", "web"]}
NEGATIVE_IS_A_VALUE = {"reaction_ms"}
"""Settings where some negative value means something (the oracle's -1: no reaction time)."""


SETTINGS = settings(max_examples=10, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


class Started(Exception):
    """A bad value got through: the command began its work."""


def refused(monkeypatch, tmp_path, argv: list[str]) -> tuple[int, str]:
    """Run `amps ARGV` in this process; (exit code, stderr). Anything that starts a session or a
    simulation raises Started instead (the value was accepted)."""
    import amps.cli.commands.experiment
    import amps.cli.commands.up

    def tripwire(*a, **kw):
        raise Started(" ".join(argv))

    monkeypatch.setattr(amps.cli.commands.up, "up", tripwire)
    monkeypatch.setattr(amps.cli.commands.experiment, "run_schedules", tripwire)
    monkeypatch.setattr(amps.cli.commands.experiment, "cmd_sweep", tripwire)
    monkeypatch.chdir(tmp_path)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = cli.main(argv)
        except SystemExit as e:
            code = e.code
    return code, err.getvalue()


def check(monkeypatch, tmp_path, command: list[str], flag: str, dest: str, value: str) -> None:
    if dest in NEGATIVE_IS_A_VALUE and value.lstrip("-").replace(".", "", 1).replace("e", "", 1).isdigit():
        return
    argv = [*command, *NEEDS.get(dest, []), f"{flag}={value}"]
    try:
        code, err = refused(monkeypatch, tmp_path, argv)
    except Started:
        raise AssertionError(f"amps {' '.join(argv)}: accepted and started") from None
    assert code == 2 and err.count("\n") == 1 and err.startswith("amps"), (argv, code, err)
    assert os.listdir(tmp_path) == [], (argv, os.listdir(tmp_path))


UP, EXPERIMENT = numeric_flags("up"), numeric_flags("experiment")


@pytest.mark.parametrize("flag", sorted(UP))
@SETTINGS
@given(data=st.data())
def test_amps_up_refuses_every_bad_number_in_one_line_before_anything_starts(monkeypatch, tmp_path, flag, data):
    check(monkeypatch, tmp_path, ["up", "--session", "p"], flag, UP[flag], data.draw(bad_values(UP[flag])))


@pytest.mark.parametrize("flag", sorted(EXPERIMENT))
@SETTINGS
@given(data=st.data())
def test_amps_experiment_refuses_every_bad_number_in_one_line_before_anything_runs(monkeypatch, tmp_path, flag, data):
    check(monkeypatch, tmp_path, ["experiment"], flag, EXPERIMENT[flag], data.draw(bad_values(EXPERIMENT[flag])))


def test_the_flags_cover_the_config():
    """Every numeric or true/false field of SessionConfig is a flag of `amps up` the property above
    covers (the cells, start and goal, are pairs: below)."""
    numeric = {f.name for f in msgspec.structs.fields(SessionConfig)
               if isinstance(f.default, (int, float)) and f.name not in ("parent_started",)}
    assert numeric <= set(UP.values()), numeric - set(UP.values())


@pytest.mark.parametrize("pair", [["nan", "1"], ["-1", "0"], ["99", "99"], ["6", "0"], ["1e300", "0"], ["a", "b"]])
@pytest.mark.parametrize("flag", ["--start", "--goal"])
def test_a_cell_off_the_table_is_one_line(monkeypatch, tmp_path, flag, pair):
    code, err = refused(monkeypatch, tmp_path, ["up", "--session", "p", flag, *pair])
    assert code == 2 and err.count("\n") == 1 and err.startswith("amps up: error:"), (pair, err)


configs = st.builds(
    SessionConfig,
    session=st.from_regex(r"[a-z][a-z0-9_-]{0,20}", fullmatch=True),
    seed=st.integers(0, 2**31 - 1), run=st.integers(0, 1000), episodes=st.integers(1, 5000),
    alpha=st.floats(0, 1), gamma=st.floats(0, 1), confidence=st.floats(0.5, 0.999), feedback_prob=st.floats(0, 1),
    accuracy=st.floats(0, 1), algorithm=st.sampled_from(["q", "ps", "amps"]),
)


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(cfg=configs)
def test_a_config_is_itself_through_every_entry(cfg):
    """Flags -> config -> a service's command line -> config, and the JSON a recording holds: equal."""
    from amps.core.errors import ConfigError
    from amps.engine.topology import validate_config
    from amps.services.cli import service_parser
    from amps.services.launcher import service_command
    from amps.services.session import session_config

    try:
        cfg = validate_config(cfg)
    except ConfigError:
        return  # a combination the rules refuse (the property above is about those)
    cmd = service_command("learner", cfg)
    back = session_config(service_parser("learner").parse_args(cmd[3:]))
    assert back == cfg
    assert msgspec.json.decode(msgspec.json.encode(cfg), type=SessionConfig) == cfg
    assert all(not (isinstance(v, float) and math.isnan(v)) for v in msgspec.structs.astuple(cfg))
