"""Recordings verify on any CPU (docs/design.md, "Determinism across machines"): the exp and log
that decide actions are built from IEEE basic operations, so every numpy dispatch level this CPU
offers (NPY_DISABLE_CPU_FEATURES per group) computes the same bits, in process, over the bus and
in verify; the committed samples made at each level verify at each level; recordings made with
numpy's own math still verify, under a comparison that says so."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from decimal import Decimal, localcontext
from pathlib import Path

import msgspec
import numpy as np
import pytest
from helpers import amps, free_port

from amps.core import ieeemath
from amps.core.ieeemath import SIMD_LEVELS, disable_above, simd
from amps.engine.storage import PLATFORM_RECORD, read

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).parent / "data"
NEW_SAMPLES = {"baseline": DATA / "sample-math1-baseline.mcap", "X86_V3": DATA / "sample-math1-x86_v3.mcap"}
"""`amps up --episodes 12 --seed 4 --session sample`, made with math ieee-1 at each level this machine has."""
OLD_SAMPLES = [DATA / "sample.mcap", DATA / "sample-format0.mcap"]
"""The same session made with numpy's own exp and log, on a CPU with AVX-512."""


def available(level: str) -> bool:
    """Whether numpy can run at `level` here (baseline always; a group only where the CPU has it)."""
    return level == "baseline" or level in simd()["found"]


LEVELS_HERE = [lv for lv in SIMD_LEVELS if available(lv)]


def at_level(level: str):
    """pytest param of one dispatch level, skipped with the levels this CPU could run where it lacks it."""
    marks = [] if available(level) else [pytest.mark.skip(
        reason=f"numpy level {level} is not on this CPU (found: {' '.join(simd()['found']) or 'none'}); "
               f"ran the levels {', '.join(LEVELS_HERE)}")]
    return pytest.param(level, marks=marks, id=level)


LEVEL_PARAMS = [at_level(lv) for lv in SIMD_LEVELS]


def level_env(level: str) -> dict[str, str]:
    return {**os.environ, "NPY_DISABLE_CPU_FEATURES": disable_above(level)}


# --- accuracy against correctly rounded values ---

def _ulps(got, want) -> int:
    return int(ieeemath.ulps(np.abs(got), np.abs(want)).max())


def _exact(fn, xs, prec: int = 60) -> np.ndarray:
    with localcontext() as ctx:
        ctx.prec = prec  # 60 digits round every result correctly; 1 + x of a tiny x needs them all (log1p)
        return np.array([float(fn(Decimal(float(x)))) for x in xs])


RNG = np.random.default_rng(20261218)


@pytest.mark.unit
@pytest.mark.parametrize("name, fn, exact, xs, most", [
    ("exp", ieeemath.exp, lambda d: d.exp(),
     np.concatenate([RNG.uniform(-745, 709, 2000), RNG.uniform(-1, 1, 2000), [0.0, -708.5, -744.4, 709.7]]), 1),
    ("log", ieeemath.log, lambda d: d.ln(),
     np.concatenate([10 ** RNG.uniform(-300, 300, 2000), RNG.uniform(0.5, 2, 2000), [1.0, 2.0, 9.0]]), 1),
    ("log1p", ieeemath.log1p, lambda d: (1 + d).ln(),
     np.concatenate([RNG.uniform(0, 1, 1000), 10 ** RNG.uniform(-40, 0, 1000), [0.0, 1.0]]), 1),
    ("logaddexp0", ieeemath.logaddexp0, lambda d: (1 + d.exp()).ln(), np.concatenate([RNG.uniform(-50, 50, 2000), [0.0]]), 2),
])
def test_within_units_in_the_last_place_of_the_correctly_rounded_value(name, fn, exact, xs, most):
    got, want = fn(xs), _exact(exact, xs, 400 if name == "log1p" else 60)
    assert _ulps(got, want) <= most, f"{name}: {_ulps(got, want)} ulp"


@pytest.mark.unit
@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # like np.exp: overflow, and the NaN it passes through
def test_special_values():
    e = ieeemath.exp(np.array([-np.inf, np.inf, np.nan, -746.0, 0.0, 710.0]))
    assert e[0] == 0 and e[1] == np.inf and np.isnan(e[2]) and e[3] == 0 and e[4] == 1.0 and e[5] == np.inf
    assert ieeemath.exp(-744.0) == float(Decimal(-744).exp())  # a subnormal result, rounded once
    lg = ieeemath.log(np.array([0.0, -1.0, np.inf, 1.0]))
    assert lg[0] == -np.inf and np.isnan(lg[1]) and lg[2] == np.inf and lg[3] == 0.0
    with pytest.raises(ValueError, match="subnormal"):
        ieeemath.log(5e-324)
    assert ieeemath.log1p(1e-300) == 1e-300
    for p in (1e-12, 0.025, 0.5, 0.975, 1 - 1e-12):
        from statistics import NormalDist

        assert abs(ieeemath.norm_ppf(p) - NormalDist().inv_cdf(p)) <= 4e-15 * max(1.0, abs(NormalDist().inv_cdf(p)))
    with pytest.raises(ValueError, match="0 < p < 1"):
        ieeemath.norm_ppf(1.0)


# --- the same bits at every level: in process, over the bus, in verify ---

PROBE = r"""
import hashlib, json, sys
import numpy as np
from amps.core import ieeemath
from amps.core.learner import Learner
from amps.core.shaping import action_probs, log_confidence
from amps.core.simulation import Condition, SimConfig, simulate
from amps.core.attention.sensor import SensorConfig
from amps.core.teacher import OracleConfig, reaction_times
from amps.core.tasks.cup import Table

g = np.random.Generator(np.random.PCG64(7))  # integer arithmetic: the same inputs everywhere
x = g.random(4096)
out = {}
def digest(a):
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]
out["exp"] = digest(ieeemath.exp((x - 1.0) * 745.0))
out["log"] = digest(ieeemath.log(x * 1e3 + 1e-300))
out["log1p"] = digest(ieeemath.log1p(x))
out["logaddexp0"] = digest(ieeemath.logaddexp0((x - 0.5) * 80.0))
out["norm_ppf"] = digest(np.array([ieeemath.norm_ppf(v) for v in x[:512] * 0.998 + 0.001]))
out["log_confidence"] = digest(log_confidence(np.arange(-2000, 2001), 0.9))
q = (x[:2000].reshape(400, 5) - 0.5) * 20.0
delta = (np.floor(x[2000:4000] * 9) - 4).astype(np.int64).reshape(400, 5)
tau = 0.001 + x[:400] * 0.5
cand = x[1000:3000].reshape(400, 5) < 0.7
cand[:, 0] = True
algos = (np.arange(400) % 3)
out["action_probs"] = digest(action_probs(algos, q, delta, tau, cand, 0.9))
out["reaction"] = digest(reaction_times(640.0, x[:512] * 0.998 + 0.001))
conds = [Condition(a, "two-sessions") for a in ("q", "ps", "amps")]
conds.append(Condition("amps", "half", SensorConfig(false_negative=0.2, false_positive=0.1, latency=1, flicker=2.0)))
cfg = SimConfig(seed=3, episodes=60, oracle=OracleConfig(confusion=0.2, accuracy=0.9))
res = simulate(conds, list(range(8)), cfg)
out["simulate"] = digest(np.concatenate([res.returns.ravel(), res.actions.ravel().astype(float), res.q.ravel()]))
lr = Learner(np.repeat([0, 1, 2, 2], 8), Table().n_states, cfg.learner)
lr.load_state_dict(res.state)
states = np.tile(np.arange(Table().n_states), (len(lr.algorithms), 1))
probs = []
for s in range(Table().n_states):
    for watched in (False, True):
        probs.append(lr.policy(np.full(len(lr.algorithms), s), np.full(len(lr.algorithms), watched),
                               np.full(len(lr.algorithms), 0.25 + 0.5 * watched))[1])
out["policy"] = digest(np.stack(probs))
out["simd"] = " ".join(ieeemath.simd()["found"])
print(json.dumps(out))
"""


def probe(level: str | None) -> dict[str, str]:
    env = os.environ.copy() if level is None else level_env(level)
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


GOLDEN = {
    "exp": "7c3fa3ec610b5847",
    "log": "a0dcd78232c4f611",
    "log1p": "36a87e5bf709bf47",
    "logaddexp0": "169f8490be57609e",
    "norm_ppf": "70c1e25d8a8f961b",
    "log_confidence": "4480b8938d8ea176",
    "action_probs": "fb85c2f092b92dfe",
    "reaction": "cdef8406be15642c",
    "simulate": "8785320e818c40af",
    "policy": "a94a8654b53fcde2",
}
"""The digests of PROBE, computed once: the same on every CPU, OS and C library (if they differ
somewhere, that machine computes a decision differently from the one that wrote a recording)."""


@pytest.mark.parametrize("level", LEVEL_PARAMS)
def test_in_process_the_same_bits_at_every_level(level):
    got = probe(level)
    simd_here = got.pop("simd").split()
    assert simd_here == [] if level == "baseline" else level in simd_here
    assert got == GOLDEN, {k: (got[k], GOLDEN[k]) for k in got if got[k] != GOLDEN[k]}


def _content(path: Path) -> list:
    """The recorded messages without what time decides (stamps, CPU seconds, arrival order), in
    today's form (an older sample's converted on read)."""
    out = []
    for topic, msg in ((e.topic, e.msg) for e in read(path).entries):
        d = msgspec.to_builtins(msg)
        d.get("header", {}).pop("stamp_ns", None)
        if topic.endswith(("/report", "/session_end", "/session_start")):
            continue  # CPU seconds, start times
        out.append((topic, json.dumps(d, sort_keys=True)))
    return sorted(out)


def _session(path: Path) -> dict:
    """What a recording says of its session step by step (its decisions, pushes, feedback and
    attention), its checkpoints and episode ends: the same for a session of today's protocol and
    of an older one (whose messages came in another pattern: schema 4 and before, three hops)."""
    from amps.replay.steps import steps_of

    s = steps_of(read(path))
    cols = {f: getattr(s, f).tolist() for f in ("episode", "step", "x", "y", "action", "perceived", "truth", "reward", "next_x",
                                                "next_y", "terminated", "truncated", "fell", "feedback", "reaction_ms",
                                                "probs", "candidates", "tau")}
    cols["checkpoints"] = {e: msgspec.to_builtins(msgspec.structs.replace(c, header=msgspec.structs.replace(c.header, stamp_ns=0, seq=0)))
                           for e, c in s.checkpoints.items()}
    cols["ends"] = {k: np.nan_to_num(v, nan=-1.0).tolist() for k, v in s.ends.items()}  # (NaN: no end recorded)
    return cols


@pytest.mark.parametrize("level", LEVEL_PARAMS)
def test_over_the_bus_the_same_recording_at_every_level(tmp_path, level):
    """The committed samples' session, made over the bus at this level, is the samples' content,
    and verifies bit for bit at every level."""
    rec = tmp_path / "s.mcap"
    out = amps("up", "--episodes", "12", "--seed", "4", "--session", "sample", "--record", rec, "--json", tmp_path / "s.json",
               "--router", f"tcp/127.0.0.1:{free_port()}", env=level_env(level), timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    made = read(rec).metadata[PLATFORM_RECORD]
    assert made["math"] == "ieee-1" and made["npy_disable_cpu_features"] == disable_above(level)
    for sample in NEW_SAMPLES.values():  # (made with schema 3, three hops a step: converted on read)
        assert _session(rec) == _session(sample)
    for other in LEVELS_HERE:
        v = amps("replay", "verify", rec, env=level_env(other))
        assert v.returncode == 0 and v.stdout.startswith("identical: ") and "bit for bit" in v.stdout, (other, v.stdout, v.stderr)


@pytest.mark.parametrize("level", LEVEL_PARAMS)
def test_committed_samples_verify_at_every_level(tmp_path, level):
    for name, sample in NEW_SAMPLES.items():
        v = amps("replay", "verify", sample, env=level_env(level))
        assert v.returncode == 0 and v.stdout.startswith("identical: session sample, 67 steps") and "bit for bit" in v.stdout, \
            (name, v.stdout, v.stderr)
    for sample in OLD_SAMPLES:  # numpy's own math, AVX-512: decisions exact, probabilities within the stated ulps
        v = amps("replay", "verify", sample, "--json", tmp_path / "v.json", env=level_env(level))
        assert v.returncode == 0 and v.stdout.startswith("equivalent: session sample, 67 steps"), v.stdout + v.stderr
        doc = json.loads((tmp_path / "v.json").read_text())
        assert doc["identical"] and not doc["bit_for_bit"] and "every decision bit for bit" in doc["comparison"]

@pytest.mark.unit

def test_samples_made_at_each_level_are_the_same_session():
    made = {lv: read(p).metadata[PLATFORM_RECORD] for lv, p in NEW_SAMPLES.items()}
    assert made["baseline"]["numpy_simd_found"] == "none" and made["X86_V3"]["numpy_simd_found"] == "X86_V3"
    assert _content(NEW_SAMPLES["baseline"]) == _content(NEW_SAMPLES["X86_V3"])

@pytest.mark.unit

def test_a_recording_of_the_old_math_verifies_under_a_named_comparison():
    from amps.replay.steps import steps_of
    from amps.replay.verify import OLD_MATH_ULPS, verify

    for sample in OLD_SAMPLES:
        rec = read(sample)
        assert PLATFORM_RECORD not in rec.metadata  # made before recordings said where
        v = verify(steps_of(rec))
        assert v.identical and not v.bit_for_bit
        assert "every decision bit for bit" in v.comparison and f"within {OLD_MATH_ULPS} units in the last place" in v.comparison
        assert v.line().startswith("equivalent: session sample, 67 steps")


def test_a_divergence_names_both_machines_and_whether_decisions_hold(tmp_path):
    from helpers import rewrite

    from amps.schemas.messages import Action

    src = NEW_SAMPLES["X86_V3"]
    bad = tmp_path / "bad.mcap"
    hit = []

    def nudge(topic, m):
        if isinstance(m, Action) and m.header.episode == 3 and not hit:
            hit.append(m)
            p = list(m.probs)
            p[0] = float(np.nextafter(p[0], 1.0))
            return msgspec.structs.replace(m, probs=p)
        return m

    rewrite(src, bad, nudge, metadata=read(src).metadata)
    v = amps("replay", "verify", bad)
    assert v.returncode == 1, v.stdout
    assert "diverges at (run 0, episode 3, step 0): action probabilities" in v.stdout
    assert "recorded on AMD" in v.stdout or "recorded on " in v.stdout
    assert "numpy 2.4.6 with SIMD X86_V3" in v.stdout and "verified on " in v.stdout and "math ieee-1" in v.stdout
    assert "every decision (action, candidates, feedback) still matches" in v.stdout


# --- nothing on the decision path calls a CPU-dependent transcendental function ---

DECISION_PATH = ["amps/core/shaping.py", "amps/core/learner.py", "amps/core/teacher.py", "amps/core/attention/sensor.py", "amps/core/tasks/cup.py", "amps/core/lanes.py",
                 "amps/core/simulation.py", "amps/core/randomness.py", "amps/core/attention/schedules.py", "amps/engine/nodes.py", "amps/engine/cores.py"]
TRANSCENDENTAL = {"exp", "exp2", "expm1", "log", "log2", "log10", "log1p", "logaddexp", "logaddexp2", "power", "float_power",
                  "sin", "cos", "tan", "tanh", "sinh", "cosh", "arctan", "arctan2", "cbrt", "lgamma", "erf", "pow", "normal",
                  "lognormal", "exponential", "standard_normal", "gamma", "poisson", "NormalDist"}

@pytest.mark.unit

def test_the_decision_path_uses_only_ieeemath_for_exp_and_log():
    found = []
    for rel in DECISION_PATH:
        tree = ast.parse((ROOT / rel).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and node.attr in TRANSCENDENTAL and isinstance(node.value, ast.Name) \
                    and node.value.id in {"np", "numpy", "math", "statistics", "rng", "random"}:
                found.append(f"{rel}:{node.lineno} {node.value.id}.{node.attr}")
            if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow) and not (
                    isinstance(node.right, ast.Constant) and node.right.value == 2):
                found.append(f"{rel}:{node.lineno} ** (pow: only squares are exact)")
            if isinstance(node, ast.ImportFrom) and node.module in {"math", "statistics"}:
                found.append(f"{rel}:{node.lineno} from {node.module} import ...")
    assert not found, found


def test_an_old_math_recording_beyond_the_tolerance_diverges_at_that_step(tmp_path):
    from helpers import rewrite

    from amps.replay.verify import OLD_MATH_ULPS
    from amps.schemas.messages import Action

    src, bad = OLD_SAMPLES[0], tmp_path / "far.mcap"
    at = (11, 0)

    def push_far(topic, m):
        if isinstance(m, Action) and (m.header.episode, m.header.step) == at:
            p = list(m.probs)
            k = max(range(len(p)), key=lambda i: p[i])
            p[k] = float((np.asarray(p[k], dtype=np.float64).view(np.int64) + 100).view(np.float64))  # 100 ulp
            return msgspec.structs.replace(m, probs=p)
        return m

    rewrite(src, bad, push_far)
    v = amps("replay", "verify", bad)
    assert v.returncode == 1
    assert f"diverges at (run 0, episode {at[0]}, step {at[1]}): action probabilities (more than {OLD_MATH_ULPS} units" in v.stdout
