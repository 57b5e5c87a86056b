"""The statistics behind k-of-n learning claims, the emulated CPUs, and the committed sweeps."""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rlcourse.blocks import claims

ROOT = Path(__file__).resolve().parents[1]
SWEEPS = sorted((ROOT / "rlcourse" / "sweeps").glob("*.json"))


def test_pass_probability_matches_enumeration():
    # Every outcome of n Bernoulli(p) runs, enumerated: an independent computation of the tail.
    for n, p in [(1, 0.3), (4, 0.7), (6, 0.95)]:
        for k in range(n + 1):
            brute = sum(
                math.prod(p if o else 1 - p for o in outcome)
                for outcome in itertools.product([0, 1], repeat=n)
                if sum(outcome) >= k
            )
            assert claims.pass_probability(k, n, p) == pytest.approx(brute, abs=1e-12)


def test_pass_probability_by_simulation():
    rng = np.random.default_rng(0)
    draws = rng.binomial(5, 0.9, size=400_000)
    assert claims.pass_probability(4, 5, 0.9) == pytest.approx(np.mean(draws >= 4), abs=3e-3)


def test_lower_bound_is_clopper_pearson():
    # All successes: the bound solves p^m = 1 - confidence in closed form.
    assert claims.success_lower_bound(24, 24) == pytest.approx(0.05 ** (1 / 24), abs=1e-9)
    # In general it is the p at which the observed count is just that unlikely.
    for s, m in [(1, 10), (7, 10), (19, 24)]:
        p = claims.success_lower_bound(s, m)
        assert claims.pass_probability(s, m, p) == pytest.approx(0.05, abs=1e-9)
    assert claims.success_lower_bound(0, 5) == 0.0
    # More evidence, a higher bound; more failures, a lower one.
    assert claims.success_lower_bound(30, 30) > claims.success_lower_bound(15, 15)
    assert claims.success_lower_bound(14, 15) < claims.success_lower_bound(15, 15)


def test_k_of_n_is_the_largest_k_that_meets_the_target():
    for n, p in [(5, 0.883), (5, 0.99), (5, 0.5), (10, 0.8)]:
        k = claims.k_of_n(n, p)
        assert k == 0 or claims.pass_probability(k, n, p) >= claims.PASS_TARGET
        assert k == n or claims.pass_probability(k + 1, n, p) < claims.PASS_TARGET
    assert claims.k_of_n(5, 0.883) == 2  # 24 successes of 24 support 2 of 5
    assert claims.k_of_n(5, 0.5) == 0


@pytest.mark.parametrize("bad", [(-1, 3, 0.5), (4, 3, 0.5), (1, 3, 1.5)])
def test_bad_arguments_are_refused(bad):
    with pytest.raises(ValueError):
        claims.pass_probability(*bad)


def test_missing_sweep_is_a_clear_error():
    with pytest.raises(FileNotFoundError, match="no committed sweep"):
        claims.Sweep.load("no_such_sweep")


TRAIN_A_LITTLE = """
import torch
torch.manual_seed(0)
net = torch.nn.Sequential(torch.nn.Linear(18, 128), torch.nn.ReLU(), torch.nn.Linear(128, 10))
opt = torch.optim.Adam(net.parameters(), lr=2e-3)
x, y = torch.randn(256, 18), torch.randn(256, 10)
for _ in range(100):
    loss = ((net(x) - y) ** 2).mean()
    opt.zero_grad()
    loss.backward()
    opt.step()
print(torch.backends.cpu.get_cpu_capability(), repr(float(loss.detach())))
"""


def _train_a_little(cpu: str) -> tuple[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in claims.ARITHMETIC_VARIABLES}
    out = subprocess.run(
        [sys.executable, "-c", TRAIN_A_LITTLE],
        env={**env, **claims.CPU_ARITHMETIC[cpu]},
        capture_output=True,
        text=True,
        check=True,
    )
    capability, loss = out.stdout.split()
    return capability.lower(), loss


def test_emulated_arithmetics_are_honoured():
    """torch reports the emulated capability, and the non-vectorised kernels take a short training
    run elsewhere than the native ones: the trajectories a claim must survive. (AVX2 and AVX-512
    kernels may agree on a small run; they disagree on some of the lectures' longer ones.)"""
    native, native_loss = _train_a_little("native")
    avx2, _ = _train_a_little("avx2")
    default, default_loss = _train_a_little("default")
    assert avx2 == "avx2" and default == "default"
    assert native != "default" and native_loss != default_loss


def _notebook_sweep_names() -> set[str]:
    names = set()
    for nb in itertools.chain((ROOT / "notebooks").glob("*.ipynb"), (ROOT / "solutions").glob("*.ipynb")):
        for cell in json.loads(nb.read_text())["cells"]:
            names.update(re.findall(r"""Sweep\.load\(["']([\w.]+)["']\)""", "".join(cell["source"])))
    return names


def test_every_sweep_a_notebook_cites_is_committed_and_covers_the_emulated_cpus():
    committed = {p.stem for p in SWEEPS}
    cited = _notebook_sweep_names()
    assert cited, "the lectures cite no sweep"
    assert cited <= committed, f"cited but not committed: {sorted(cited - committed)}"
    for name in cited:
        sweep = claims.Sweep.load(name)
        assert set(sweep.cpus) == set(claims.CPU_ARITHMETIC), (name, sweep.cpus)
        assert len({r["seed"] for r in sweep.runs}) >= 3, name


@pytest.mark.parametrize("path", SWEEPS, ids=[p.stem for p in SWEEPS])
def test_sweep_files_are_well_formed(path):
    data = json.loads(path.read_text())
    assert data["claim"] and data["machine"] and data["script"].startswith("python tools/sweeps.py")
    seen = set()
    for r in data["runs"]:
        assert r["cpu"] in claims.CPU_ARITHMETIC and isinstance(r["passed"], bool)
        assert (r["cpu"], r["seed"]) not in seen, "a run is in the file twice"
        seen.add((r["cpu"], r["seed"]))


@pytest.mark.parametrize("p", [0.3, 0.819, 0.883, 0.95, 0.999])
def test_attempts_needed_is_the_fewest_seeds_that_meet_the_target(p):
    m = claims.attempts_needed(p)
    assert 1 - (1 - p) ** m >= claims.PASS_TARGET
    assert m == 1 or 1 - (1 - p) ** (m - 1) < claims.PASS_TARGET


def test_runs_that_two_arithmetics_round_alike_count_once():
    run = {"seed": 0, "passed": True, "metrics": {"solved_step": 4000, "train_s": 3.0}}
    other = {"seed": 0, "passed": True, "metrics": {"solved_step": 9000, "train_s": 3.0}}
    sweep = claims.Sweep(
        "x",
        "solves",
        (
            {**run, "cpu": "native"},
            {**run, "cpu": "avx2", "metrics": {"solved_step": 4000, "train_s": 5.0}},  # the same trajectory
            {**other, "cpu": "default"},
        ),
        "m",
    )
    assert sweep.trials == 2 and sweep.successes == 2
