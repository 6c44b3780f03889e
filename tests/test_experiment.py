"""The batched runner: reproducible, batch-independent, and the paper's findings at 100 runs."""

import json
import subprocess
import sys

import numpy as np
import pytest

from amps.core.simulation import Condition, SimConfig, simulate
from amps.lab.experiment import run_schedules, welch

CFG = SimConfig(seed=11, episodes=40)


def test_same_seed_same_result_bit_for_bit():
    cs = [Condition("amps", "two-sessions"), Condition("ps", "half")]
    a, b = simulate(cs, range(5), CFG), simulate(cs, range(5), CFG)
    assert np.array_equal(a.returns, b.returns) and np.array_equal(a.q, b.q)
    assert np.array_equal(a.actions, b.actions) and np.array_equal(a.feedback, b.feedback)
    c = simulate(cs, range(5), SimConfig(seed=12, episodes=40))
    assert not np.array_equal(a.returns, c.returns)


def test_a_run_does_not_depend_on_its_batch():
    many = simulate([Condition(a, "two-sessions") for a in ("q", "ps", "amps")], range(6), CFG)
    alone = simulate([Condition("amps", "two-sessions")], [4], CFG)
    lane = many.lanes_of(Condition("amps", "two-sessions")).start + 4
    assert np.array_equal(many.returns[lane], alone.returns[0])
    assert np.array_equal(many.q[lane], alone.q[0])
    assert np.array_equal(many.actions[lane], alone.actions[0])


def test_no_feedback_while_unattended_and_actions_are_recorded():
    r = simulate([Condition("ps", "two-sessions")], range(3), CFG)
    fb_per_episode = np.abs(r.feedback).sum(axis=2)
    assert (fb_per_episode[~r.attended] == 0).all()
    assert (fb_per_episode[r.attended] > 0).any()
    assert ((r.actions >= 0).sum() == r.steps)


def test_welch_matches_hand_formula():
    a, b = [1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0, 8.0, 10.0]
    w = welch(a, b)
    va, vb = np.var(a, ddof=1) / 4, np.var(b, ddof=1) / 5
    assert w.t == pytest.approx((2.5 - 6.0) / np.sqrt(va + vb))
    assert w.df == pytest.approx((va + vb) ** 2 / (va**2 / 3 + vb**2 / 4))
    assert w.increase_pct == pytest.approx((2.5 - 6.0) / 6.0 * 100)


def test_paper_findings_at_100_runs():
    _, docs = run_schedules(["two-sessions"], ["amps", "ps", "q"], 100, SimConfig(seed=0))
    d = docs["two-sessions"]
    amps, ps, q = (d["algorithms"][k] for k in ("amps", "ps", "q"))
    assert d["comparison"]["amps_vs_ps"]["p"] < 0.01 and amps["auc_mean"] > ps["auc_mean"]
    assert d["comparison"]["ps_vs_q"]["p"] < 1e-6 and d["comparison"]["amps_vs_q"]["p"] < 1e-6
    assert q["auc_mean"] < 0 < ps["auc_mean"] < amps["auc_mean"]  # Q-learning alone does not learn the task here
    assert amps["dropped_unattended_mean"] < ps["dropped_unattended_mean"]


def amps_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "amps.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_cli_writes_json_of_the_documented_shape(tmp_path):
    out = amps_cli("experiment", "--schedule", "0-4,10-14", "--algorithms", "amps,ps", "--runs", "4",
                   "--episodes", "20", "--seed", "3", "--json", str(tmp_path / "o.json"),
                   "--plot", str(tmp_path / "o.png"), "--no-progress")
    assert out.returncode == 0, out.stderr
    doc = json.loads((tmp_path / "o.json").read_text())
    assert (doc["schedule"], doc["runs"], doc["episodes"], doc["seed"]) == ("0-4,10-14", 4, 20, 3)
    for name in ("amps", "ps"):
        a = doc["algorithms"][name]
        assert len(a["returns"]) == 4 and all(len(r) == 20 for r in a["returns"])
        assert a["auc_mean"] == pytest.approx(np.mean([sum(r) for r in a["returns"]]))
        assert isinstance(a["auc_sd"], float) and isinstance(a["dropped_unattended_mean"], float)
    assert set(doc["comparison"]["amps_vs_ps"]) >= {"increase_pct", "t", "df", "p"}
    assert (tmp_path / "o.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| amps |" in out.stdout and "amps vs ps" in out.stdout


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--schedule", "sometimes"], "unknown attention schedule"),
        (["--algorithms", "amps,dqn"], "unknown algorithm"),
        (["--runs", "0"], "whole number of runs in 1..100,000"),
        (["--seed", "-4"], "non-negative"),
        (["--accuracy", "1.2"], "--accuracy 1.2: expected a number <= 1.0"),
    ],
)
def test_cli_bad_values_one_line_exit_2(args, needle):
    out = amps_cli("experiment", *args)
    assert out.returncode == 2
    assert needle in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_cli_paper_writes_figures_and_summary(tmp_path):
    out = amps_cli("experiment", "--paper", "--runs", "3", "--episodes", "30", "--out", str(tmp_path), "--no-progress")
    assert out.returncode == 0, out.stderr
    for s in ("two-sessions", "half", "always"):
        assert (tmp_path / f"{s}.png").stat().st_size > 0
        assert json.loads((tmp_path / f"{s}.json").read_text())["schedule"] == s
    summary = (tmp_path / "summary.md").read_text()
    assert summary.count("| amps |") == 3 and "two-sessions" in summary
