"""The noisy attention sensor: rates, latency, flicker, validation, and its sweeps."""

import json

import numpy as np
import pytest
from helpers import amps

from amps.core.attention.sensor import NoisySensor, SensorConfig
from amps.core.simulation import Condition, SimConfig, simulate


def run_sensor(cfg: SensorConfig, truth: np.ndarray, seed: int = 0) -> np.ndarray:
    s = NoisySensor([cfg])
    u = np.random.default_rng(seed).random(len(truth))
    one = np.array([True])
    return np.array([s.perceive(truth[i : i + 1], u[i : i + 1], one)[0] for i in range(len(truth))])


def markov_sd(p: float, flicker: float, n: int) -> float:
    """SD of the error rate measured over n steps of the sensor's two-state chain: the binomial SD
    inflated by (1 + rho) / (1 - rho), rho = P(stay) - P(enter) the chain's lag-1 autocorrelation."""
    if flicker:
        stay, enter = 1 - 1 / flicker, p / (1 - p) / flicker
    else:
        stay = enter = p
    rho = stay - enter
    return float(np.sqrt(p * (1 - p) / n * (1 + rho) / (1 - rho)))


TRUTH = (np.arange(40000) // 400) % 2 == 0  # blocks of 400 steps, half attended


@pytest.mark.parametrize("fn, fp, flicker", [(0.2, 0.05, 0.0), (0.2, 0.05, 5.0), (0.5, 0.1, 2.0), (0.0, 0.3, 0.0)])
def test_error_rates_match_within_4_sd(fn, fp, flicker):
    got = run_sensor(SensorConfig(fn, fp, 0, flicker), TRUTH)
    err = got != TRUTH
    for rate, sel in ((fn, TRUTH), (fp, ~TRUTH)):
        assert abs(err[sel].mean() - rate) < 4 * markov_sd(rate, flicker, int(sel.sum())) + 1e-12


def test_flicker_is_the_mean_error_run_length():
    err = run_sensor(SensorConfig(0.3, 0.3, 0, 6.0), TRUTH, seed=1) != TRUTH
    edges = np.diff(np.r_[0, err.astype(int), 0])
    runs = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
    assert abs(runs.mean() - 6.0) < 0.5  # ~2,000 runs, geometric with mean 6: SD of the mean ~0.12
    ind = run_sensor(SensorConfig(0.3, 0.3, 0, 0.0), TRUTH, seed=1) != TRUTH
    e2 = np.diff(np.r_[0, ind.astype(int), 0])
    assert abs((np.flatnonzero(e2 == -1) - np.flatnonzero(e2 == 1)).mean() - 1 / 0.7) < 0.1


def test_latency_without_noise_is_a_pure_delay():
    truth = np.array([1, 1, 0, 0, 1, 0, 1, 1, 1, 0], dtype=bool)
    got = run_sensor(SensorConfig(latency=3), truth)
    assert got.tolist() == [False, False, False] + truth[:-3].tolist()


def test_inactive_lanes_do_not_advance():
    s = NoisySensor([SensorConfig(latency=1), SensorConfig(latency=1)])
    s.perceive(np.array([True]), np.zeros(1), np.array([0]))  # only lane 0 steps
    out = s.perceive(np.array([False, False]), np.zeros(2), np.array([0, 1]))
    assert out.tolist() == [True, False]


@pytest.mark.parametrize("kw, needle", [({"false_negative": 1.0}, "false-negative"), ({"latency": -1}, "latency"),
                                         ({"flicker": 0.5}, "flicker"), ({"false_positive": 0.6, "flicker": 1.0}, "too short")])
def test_bad_sensor_settings(kw, needle):
    with pytest.raises(ValueError, match=needle):
        SensorConfig(**kw)


def test_ps_ignores_the_sensor_and_amps_sees_it():
    cfg = SimConfig(seed=3, episodes=40)
    noisy = SensorConfig(0.3, 0.2, 1, 3.0)
    r = simulate([Condition(a, "half", s) for a in ("ps", "amps") for s in (None, noisy)], range(4), cfg)
    ret = {c: r.returns[r.lanes_of(c)] for c in r.conditions}
    assert np.array_equal(ret[Condition("ps", "half")], ret[Condition("ps", "half", noisy)])
    assert not np.array_equal(ret[Condition("amps", "half")], ret[Condition("amps", "half", noisy)])


def test_sweep_cli_grid(tmp_path):
    out = amps("experiment", "--attention", "noisy", "--sweep", "false-negative=0,0.4", "--sweep", "false-positive=0,0.2",
               "--algorithms", "amps,ps",
               "--runs", 5, "--episodes", 30, "--json", tmp_path / "s.json", "--plot", tmp_path / "s.png", "--no-progress")
    assert out.returncode == 0, out.stderr
    doc = json.loads((tmp_path / "s.json").read_text())
    assert len(doc["points"]) == 2 * 2 * 2 and doc["sweeps"] == {"false-negative": [0.0, 0.4], "false-positive": [0.0, 0.2]}
    zero = next(p for p in doc["points"] if p["algorithm"] == "amps" and p["false-negative"] == 0 and p["false-positive"] == 0)
    plain = simulate([Condition("amps", "two-sessions")], range(5), SimConfig(seed=0, episodes=30))
    assert zero["auc_mean"] == pytest.approx(plain.returns.sum(axis=1).mean())  # no noise = no sensor
    assert zero["perceived_wrong_attended"] == 0.0
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"
    acc = amps("experiment", "--sweep", "accuracy=1,0.7", "--algorithms", "amps", "--runs", 3, "--episodes", 20, "--no-progress")
    assert acc.returncode == 0 and "| 0.7 | amps |" in acc.stdout
    bad = amps("experiment", "--sweep", "loudness=1,2")
    assert bad.returncode == 2 and "--sweep takes NAME=" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


def test_experiment_accepts_the_noisy_sensor(tmp_path):
    out = amps("experiment", "--attention", "noisy", "--false-negative", "0.2", "--latency", "2", "--flicker", "5",
               "--algorithms", "amps", "--runs", 3, "--episodes", 20, "--json", tmp_path / "n.json", "--no-progress")
    assert out.returncode == 0, out.stderr
    doc = json.loads((tmp_path / "n.json").read_text())
    assert doc["attention"] == "noisy" and doc["sensor"]["latency"] == 2
    sim = simulate([Condition("amps", "two-sessions", SensorConfig(0.2, 0.0, 2, 5.0))], range(3), SimConfig(seed=0, episodes=20))
    assert doc["algorithms"]["amps"]["returns"] == sim.returns.tolist()
