"""Every flag strict, every error one line: a flag that would be ignored is refused, values are
checked where they are parsed (before any work), and only a user's error is shown as one."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import Lines, amps, amps_here, amps_popen, free_port

SAMPLE = Path(__file__).parent / "data" / "sample.mcap"
ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("args, needle", [
    (["experiment", "--false-negative", "0.3"], "--false-negative: noisy-sensor settings need --attention noisy"),
    (["experiment", "--sweep", "false-negative=0,0.2"], "noisy-sensor settings need --attention noisy"),
    (["up", "--false-negative", "0.3"], "--false-negative 0.3: noisy-sensor settings need --attention noisy"),
    (["up", "--conditions", "ps/never", "--algorithm", "q"], "--algorithm: --conditions names each condition's algorithm"),
    (["up", "--runs", "2", "--reaction-ms", "300"], "recorded for one lane (a study's); 2 lanes record none"),
    (["up", "--feedback-window", "5"], "--feedback-window 5.0: settings of the web teacher's page: they go with --teacher web"),
    (["up", "--idle-after", "3"], "--idle-after 3.0: the page's idle limit goes with --attention page"),
    (["experiment", "--paper", "--schedule", "half"], "--schedule: --paper runs its own set"),
    (["experiment", "--paper", "--algorithms", "q"], "--algorithms: --paper runs its own set"),
    (["experiment", "--paper", "--sweep", "accuracy=1,0.9"], "--sweep: --paper runs its own set"),
    (["experiment", "--out", "results/x"], "--out: only --paper writes a folder"),
    (["experiment", "--plot", "out.txt"], "expected a file name ending in .png"),
    (["experiment", "--json", "/nonexistent/dir/x.json"], "folder /nonexistent/dir does not exist"),
    (["resume", SAMPLE, "--from-episode", "4", "--episodes", "8", "--live", "--runs", "5"], "--runs: --live runs one session"),
    (["resume", SAMPLE, "--from-episode", "4", "--episodes", "8", "--live", "--plot", "x.png"], "--plot: --live runs one"),
    (["resume", SAMPLE, "--from-episode", "4", "--episodes", "8", "--record", "x.mcap"], "--record: these go with --live"),
    (["up", "--record", "x.mcap", "--no-record"], "--record: --no-record runs without a recording"),
    (["up", "--services", "environment,learner"], "--services lacks attention, teacher"),
    (["up", "--router", "foo"], "expected a Zenoh endpoint"),
    (["router", "--listen", "foo"], "expected a Zenoh endpoint"),
    (["up", "--connect", "tcp/127.0.0.1:99999"], "expected a Zenoh endpoint"),
    (["replay", "play", SAMPLE, "--start-episode", "-3"], "expected a non-negative integer"),
    (["replay", "play", SAMPLE, "--start-episode", "500"], "--start-episode 500: the recording holds episodes 0..11"),
    (["replay", "play", SAMPLE, "--rate", "0"], "expected a positive number"),
    (["replay", "verify", SAMPLE, "--replace", "episodes=50"], "--replace episodes: not a setting a counterfactual can change"),
    (["replay", "verify", SAMPLE, "--replace", "false_negative=0.3"], "--false-negative 0.3: noisy-sensor settings need --attention noisy"),
    (["replay", "verify", SAMPLE, "--replace", "confidence=high"], "--replace confidence: expected a float"),
    (["export", SAMPLE, "--out", "README.md"], "README.md exists and is not a folder"),
    (["service", "learner", "--false-negative", "0.2"], "--false-negative 0.2: noisy-sensor settings need --attention noisy"),
    (["service", "learner", "--parent", "x.mcap"], "--parent goes with a resumed session"),
    (["up", "--teacher", "human"], "unknown teacher 'human'; choose from oracle"),
    (["up", "--services", "environment,attention,teacher,learner", "--record", "x.mcap"], "--services has no recorder"),
    (["up", "--no-record", "--services", "environment,attention,teacher,learner,recorder,recorder"], "--no-record"),
    (["up", "--parent-recording", str(SAMPLE)], "--parent-recording goes with --first-episode"),
    (["up", "--first-episode", "4", "--parent-recording", "/nonexistent.mcap"], "--parent-recording /nonexistent.mcap: no such"),
    (["up", "--first-episode", "4", "--parent-recording", str(SAMPLE), "--record", str(SAMPLE)], "is the parent recording"),
    (["resume", SAMPLE, "--from-episode", "4", "--episodes", "8", "--live", "--record", str(SAMPLE)], "is the recording it resumes"),
    (["resume", SAMPLE, "--from-episode", "4", "--episodes", "8", "--live", "--new-session", "a/b"], "session id 'a/b'"),
    (["replay", "play", SAMPLE, "--session", "a/b"], "session id 'a/b'"),
    (["replay", "play", SAMPLE, "--wait-for", "nosuch"], "--wait-for nosuch: not a service"),
    (["replay", "play", SAMPLE, "--wait-timeout", "5"], "--wait-timeout: goes with --wait-for"),
    (["replay", "play", SAMPLE, "--loop", "--require-listener"], "--require-listener: --loop plays until interrupted"),
    (["replay", "verify", SAMPLE, "--replace", "confidence=0.8", "--replace", "confidence=0.7"], "confidence is given twice"),
    (["replay", "verify", SAMPLE, "--replace", "algorithm=ps", "--algorithm", "q"], "give the algorithm once"),
    (["experiment", "--sweep", "accuracy=1,0.9", "--accuracy", "0.9"], "--accuracy: also swept by --sweep"),
    (["experiment", "--algorithms", "amps,amps"], "an algorithm is named twice"),
    (["experiment", "--schedule", "0-200", "--episodes", "100"], "names episode 200, past the 100 episodes"),
    (["export", SAMPLE, "--out", ""], "expected a folder, got an empty name"),
    (["info", SAMPLE, "--colour"], "amps info: error: unrecognized arguments: --colour"),
    (["up", "--credentials", "tests"], "--credentials goes with --connect"),
    (["up", "--connect", "tcp/127.0.0.1:7447", "--open-bus"], "--open-bus: --connect joins an existing router"),
    (["up", "--connect", "tcp/127.0.0.1:7447", "--credentials", "tests"], "no environment.json5 (make them with `amps keys"),
    (["up", "--connect", "tcp/127.0.0.1:7447", "--credentials", "nosuch"], "--credentials: nosuch: no such folder"),
    (["keys", "tests", "--session", "s"], "tests is not empty: keys are made once"),
    (["keys", "/tmp/amps-never-made", "--session", "a/b"], "session id 'a/b'"),
    (["keys", "/tmp/amps-never-made"], "the following arguments are required: --session"),
    (["keys", "/tmp/amps-never-made", "--session", "s", "--tls", "tests"], "--tls tests: no ca.pem, router.pem, router-key.pem"),
    (["router", "--config", "nosuch.json5"], "nosuch.json5: no such file"),
])
def test_a_flag_that_would_be_ignored_is_one_error_line(args, needle):
    """In this process: the parser and the checks are the command's own (the next test is the same
    error as a process of its own: exit code 2, one line)."""
    out = amps_here(*args, cwd=ROOT)
    assert out.returncode == 2, out.stdout + out.stderr
    assert needle in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
    assert out.stderr.startswith("amps"), out.stderr


def test_a_flag_error_is_one_line_and_exit_2_as_a_process_too():
    for args in (["up", "--router", "foo"], ["replay", "verify", SAMPLE, "--replace", "episodes=50"]):
        out = amps(*args, timeout=60, cwd=ROOT)
        assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1 and out.stderr.startswith("amps"), out.stderr


def test_replace_takes_comma_joined_settings(tmp_path):
    out = amps("replay", "verify", SAMPLE, "--replace", "attention=noisy,false_negative=0.3,schedule=0-3,6-9")
    assert out.returncode == 0, out.stderr
    assert "counterfactual attention=noisy, false_negative=0.3, schedule=0-3,6-9:" in out.stdout


def test_a_counterfactual_under_another_schedule_is_that_run(tmp_path):
    """--replace schedule: the tracker, the teacher's truth and the oracle's feedback follow the new
    schedule; every source is seeded, so the result is run 0 of that schedule."""
    from amps.core.simulation import Condition, SimConfig, simulate

    out = amps("replay", "verify", SAMPLE, "--replace", "schedule=never", "--json", "new/cf.json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr  # and its folder, under the working directory, is made
    import json

    c = json.loads((tmp_path / "new" / "cf.json").read_text())
    assert c["diverged_at"] is not None
    assert c["returns"] == simulate([Condition("amps", "never")], [0], SimConfig(seed=4, episodes=12)).returns[0].tolist()


def test_a_counterfactual_shows_what_differs():
    out = amps("replay", "verify", SAMPLE, "--replace", "confidence=0.8")
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("  episode")]
    assert lines and all("probabilities" in ln or "candidates" in ln for ln in lines), out.stdout
    assert all("->" in ln.split("probabilities")[-1] for ln in lines if "probabilities" in ln)


def test_a_bug_keeps_its_traceback_and_exits_1():
    code = ("import sys, amps.cli as c, amps.cli.commands.info as r\n"
            "def boom(args):\n    raise ValueError('a bug, not a user error')\n"
            f"r.cmd_info = boom\nsys.exit(c.main(['info', {str(SAMPLE)!r}]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 1 and "Traceback" in out.stderr and "ValueError: a bug" in out.stderr


def test_the_environment_says_what_it_waits_for_and_gives_up_in_time():
    out = amps("service", "environment", "--session", "alone", "--listen", f"tcp/127.0.0.1:{free_port()}",
               "--ready-timeout", "1", timeout=60)
    assert out.returncode == 1
    assert "did not come up within 1 s: attention, learner, recorder, teacher" in out.stderr, out.stderr


def test_waiting_for_peers_is_interruptible():
    p = amps_popen("service", "environment", "--session", "alone", "--listen", f"tcp/127.0.0.1:{free_port()}")
    Lines(p.stderr).wait_for("amps.environment INFO up in session alone")
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=30) == 1


def test_play_with_nobody_listening_says_so():
    port = free_port()
    base = ["replay", "play", SAMPLE, "--as-fast-as-possible", "--listen", f"tcp/127.0.0.1:{port}"]
    out = amps(*base)
    assert out.returncode == 0 and "no subscriber heard any of them" in out.stderr, out.stderr
    strict = amps(*base, "--require-listener")
    assert strict.returncode == 1 and "no subscriber heard" in strict.stderr


def test_play_waiting_for_a_service_that_never_comes_says_so_and_gives_up_in_time():
    out = amps("replay", "play", SAMPLE, "--wait-for", "recorder", "--wait-timeout", "6", "--listen",
               f"tcp/127.0.0.1:{free_port()}")
    assert out.returncode == 2 and "did not come up within 6 s: recorder" in out.stderr, out.stderr
    assert "amps.play INFO waiting for recorder of session sample" in out.stderr, out.stderr


# --- every numeric session setting is checked at its one constructor, before anything starts ---

BAD_NUMBERS = ["nan", "inf", "-inf", "-5", "1e300", "abc"]
NUMERIC_FLAGS = ["run", "seed", "episodes", "alpha", "gamma", "tau", "tau_decay", "confidence", "unseen_prob", "feedback_prob",
                 "accuracy", "confusion", "reaction_ms", "false_negative", "false_positive", "latency", "flicker", "idle_after",
                 "feedback_window", "step_delay", "stall_timeout", "first_episode", "checkpoint_every"]


@pytest.mark.unit
@pytest.mark.parametrize("flag", NUMERIC_FLAGS)
def test_every_numeric_setting_refuses_nan_infinities_negatives_huge_and_wrong_types(flag):
    """The flags of `amps up` and of every service go through services.session.session_config (the
    limits on SessionConfig's fields, then the cross-field rules): each bad value is a ConfigError or
    an argparse error, never a config that reaches a service."""
    import argparse

    import msgspec

    from amps.core.errors import ConfigError
    from amps.schemas.messages import SessionConfig
    from amps.services.cli import service_parser
    from amps.services.session import session_config

    parser = service_parser("learner")
    parser.exit_on_error = False
    default = getattr(SessionConfig(), flag)
    extra = ["--attention", "noisy"] if flag in ("false_negative", "false_positive", "latency", "flicker") else []
    extra += ["--teacher", "web"] if flag in ("feedback_window", "step_delay") else []
    extra += ["--attention", "page", "--teacher", "web"] if flag == "idle_after" else []
    for bad in BAD_NUMBERS:
        try:
            args = parser.parse_args(["--session", "x", *extra, f"--{flag.replace('_', '-')}", bad])
        except (argparse.ArgumentError, SystemExit):
            continue  # refused by its flag's type, before any config
        try:
            cfg = session_config(args)
        except ConfigError:
            continue
        value = getattr(cfg, flag)
        # What is left: a value the session can run (a huge seed or run is refused above; -5 of a
        # count is refused; only values inside the limits get here).
        assert value == value and abs(value) != float("inf") and value >= 0, (flag, bad, value)
        assert msgspec.convert(msgspec.to_builtins(cfg), SessionConfig) == cfg
        assert bad not in ("nan", "inf", "-inf", "-5"), (flag, bad, value, default)


@pytest.mark.parametrize("args, needle", [
    (["--attention", "noisy", "--flicker", "nan"], "--flicker nan: expected a number >= 0.0"),
    (["--attention", "page", "--teacher", "web", "--idle-after", "-5"], "--idle-after -5.0: expected a number > 0.0"),
    (["--tau", "inf"], "--tau inf: expected a number <= 1000000.0"),
    (["--run", "9223372036854775808"], "--run 9223372036854775808: expected a whole number <= 2147483647"),
    (["--episodes", "1000000000000"], "--episodes 1000000000000: expected a whole number <= 1000000"),
    (["--tau", "5e-324", "--tau-decay", "0.5"], "--tau 5e-324: expected a number >= 1e-250"),
    (["--tau", "1e-200", "--tau-decay", "0.5", "--episodes", "300"], "falls below 1e-250 at episode 167 of 300"),
    (["--json", "/proc/x.json"], "/proc/x.json: cannot be written"),
    (["--record", "x.txt"], "x.txt: expected a file name ending in .mcap"),
])
def test_amps_up_refuses_bad_settings_in_one_line_before_anything_starts(tmp_path, args, needle):
    out = amps("up", "--session", "bad", *args, cwd=tmp_path)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and needle in out.stderr, out.stderr[-2000:]
    assert not list(tmp_path.rglob("*.mcap")) and not (tmp_path / "recordings").exists()


@pytest.mark.parametrize("args, needle", [
    (["--attention", "noisy", "--flicker", "nan"], "--flicker nan: expected a number >= 0.0"),
    (["--attention", "noisy", "--flicker", "0.5"], "flicker is a mean error-run length"),
    (["--attention", "noisy", "--latency", "1000000"], "--latency 1000000: expected a whole number <= 10000"),
    (["--episodes", "80000", "--runs", "1", "--algorithms", "amps"], "falls below 1e-250 at episode 57208 of 80000"),
])
def test_amps_experiment_refuses_what_would_run_wrong(args, needle):
    out = amps("experiment", *args)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and needle in out.stderr, out.stderr[-2000:]


@pytest.mark.parametrize("args", [[], ["--record", "recordings/bad.mcap"]])
def test_amps_up_never_replaces_a_recording_unasked(tmp_path, args):
    """A second `amps up` of the same session (or --record) is refused in one line, the recording
    untouched; --overwrite says to replace it, and goes with a recording only."""
    (tmp_path / "recordings").mkdir()
    old = tmp_path / "recordings" / "bad.mcap"
    old.write_bytes(b"the first session's data")
    out = amps("up", "--session", "bad", *args, cwd=tmp_path)
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr[-2000:]
    assert "recordings/bad.mcap exists (a recorded session): pass --overwrite" in out.stderr, out.stderr
    assert old.read_bytes() == b"the first session's data" and sorted(p.name for p in tmp_path.rglob("*")) == ["bad.mcap", "recordings"]
    out = amps("up", "--session", "bad", "--no-record", "--overwrite", cwd=tmp_path)
    assert out.returncode == 2 and "--overwrite: there is no recording to replace" in out.stderr and out.stderr.count("\n") == 1, out.stderr


def test_overwrite_replaces_the_old_chain_whole(tmp_path):
    """--overwrite replaces the recording and the parts its restarts wrote: none of the old chain is
    left to be taken for the new session's (its first restart would have been numbered after them)."""
    (tmp_path / "recordings").mkdir()
    for name in ("bad.mcap", "bad.restart1.mcap", "bad.restart2.mcap", "other.restart1.mcap"):
        (tmp_path / "recordings" / name).write_bytes(b"an older session")
    out = amps("up", "--session", "bad", "--episodes", 3, "--overwrite", "--router", f"tcp/127.0.0.1:{free_port()}",
               cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "removed recordings/bad.mcap and the parts its restarts wrote (bad.restart1.mcap, bad.restart2.mcap)" in out.stderr
    assert sorted(p.name for p in (tmp_path / "recordings").iterdir()) == ["bad.mcap", "other.restart1.mcap"]
    assert (tmp_path / "recordings" / "bad.mcap").read_bytes()[:8] != b"an older"


@pytest.mark.unit
@pytest.mark.parametrize("rule", range(4), ids=["sensor", "idle", "oracle", "web"])
def test_every_setting_that_needs_another_is_refused_without_it(rule):
    """The rules of settings that matter only with another (amps.engine.nodes.NEEDS, data): each of its
    settings given away from its default, without what it needs, is one line at the one
    constructor (a flag is never accepted and ignored); with what it needs, it is taken."""
    import msgspec

    from amps.core.errors import ConfigError
    from amps.engine.nodes import NEEDS
    from amps.engine.topology import validate_config
    from amps.schemas.messages import SessionConfig

    r = NEEDS[rule]
    companion = {"noisy": {}, "page": {"teacher": "web"}, "oracle": {}, "web": {}}
    other = {"attention": "scheduled", "teacher": "oracle" if r.values == ("web",) else "web"}[r.field]
    for name in r.settings:
        default = getattr(SessionConfig(), name)
        value = {"flicker": 2.0, "latency": 2, "silent_cell": 9}.get(
            name, not default if isinstance(default, bool) else {float: 0.25, int: 300}[type(default)])
        away = {r.field: other, **({"attention": "scheduled"} if r.field == "teacher" else {})}
        with pytest.raises(ConfigError, match=re.escape(f"--{name.replace('_', '-')} ") + ".*" + re.escape(r.why)):
            validate_config(SessionConfig(session="x", **away, **{name: value}))
        ok = msgspec.structs.replace(SessionConfig(session="x"), **{r.field: r.values[0], **companion[r.values[0]], name: value})
        assert getattr(validate_config(ok), name) == value
