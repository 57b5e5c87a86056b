"""Claims about learning, asserted so that they hold on every student's machine.

A training run's trajectory depends on the CPU it runs on: torch, MKL and oneDNN pick
their kernels by instruction set, sums round differently, and after a few hundred updates
two machines follow two different runs from the same seed. A claim such as "this agent
solves CartPole" is therefore a claim about a *distribution* of runs, and the course
asserts it in one of two ways:

- **k of n**: the notebook trains ``n`` seeds and asserts that at least ``k`` of them
  succeed. ``k`` comes from a committed sweep (``tools/sweeps.py``; its results are
  ``rlcourse/sweeps/*.json``) over seeds and over the CPU arithmetics below: the sweep's
  success count gives a one-sided lower confidence bound ``p_lo`` on one run's success
  probability (Clopper and Pearson 1934), and ``k`` is the largest count that ``n``
  runs reach with probability >= 99.9% when each succeeds with probability ``p_lo``.
- **a margin**: one run, and a threshold on a continuous measure that every run of the
  sweep clears by a stated margin.

:data:`CPU_ARITHMETIC` names the emulated CPUs: the environment variables that make
torch, MKL and oneDNN use the kernels of an AVX2 machine or of a machine without vector
units, on this one.

>>> round(pass_probability(4, 5, 0.99), 5)
0.99902
>>> success_lower_bound(20, 20) > 0.86
True
>>> k_of_n(5, 0.99)
4
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from typing import Any

#: The target: a correct implementation passes a k-of-n assert with at least this probability.
PASS_TARGET = 0.999

#: Confidence of the lower bound on one run's success probability taken from a sweep.
SWEEP_CONFIDENCE = 0.95

#: A one-run claim "measure <= bound" (or >=) is asserted only where every run of its sweep met the
#: bound with this factor to spare: the run in the notebook is one more draw from the same spread.
MARGIN = 1.5

#: Emulated CPUs. "native" leaves every library to choose; "avx2" is the arithmetic of most
#: AMD and older Intel laptops; "default" is torch's non-vectorised kernels (with MKL and
#: oneDNN limited to SSE4), the farthest from a modern x86 CPU that one machine can emulate.
#: Each variable must be set before the library is imported, so a claim is run under one in a
#: fresh process (``tools/sweeps.py``, ``tools/portability.py``).
CPU_ARITHMETIC: dict[str, dict[str, str]] = {
    "native": {},
    "avx2": {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"},
    "default": {
        "ATEN_CPU_CAPABILITY": "default",
        "MKL_ENABLE_INSTRUCTIONS": "SSE4_2",
        "ONEDNN_MAX_CPU_ISA": "SSE41",
    },
}


#: Every variable that some entry of :data:`CPU_ARITHMETIC` sets.
ARITHMETIC_VARIABLES: tuple[str, ...] = tuple(sorted({k for env in CPU_ARITHMETIC.values() for k in env}))


def cpu_name() -> str:
    """The CPU's model name (from ``/proc/cpuinfo`` where there is one): a sweep or a timing is
    recorded with the machine it was measured on."""
    import platform

    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def pass_probability(k: int, n: int, p: float) -> float:
    """P(at least ``k`` of ``n`` independent runs succeed), each with probability ``p``.

    >>> pass_probability(0, 3, 0.1)
    1.0
    >>> round(pass_probability(2, 2, 0.5), 6)
    0.25
    """
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n; got k={k}, n={n}")
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"p must be a probability; got {p}")
    return min(1.0, sum(math.comb(n, j) * p**j * (1 - p) ** (n - j) for j in range(k, n + 1)))


def success_lower_bound(successes: int, trials: int, confidence: float = SWEEP_CONFIDENCE) -> float:
    """One-sided Clopper-Pearson lower bound on a success probability.

    The largest ``p`` such that ``successes`` or more of ``trials`` runs would be seen with
    probability at most ``1 - confidence`` (found by bisection on the binomial tail, which
    is increasing in ``p``). With every run a success it is ``(1 - confidence)^(1/trials)``.

    >>> round(success_lower_bound(10, 10), 4) == round(0.05 ** 0.1, 4)
    True
    >>> success_lower_bound(0, 10)
    0.0
    """
    if not 0 <= successes <= trials or trials < 1:
        raise ValueError(f"need 0 <= successes <= trials and trials >= 1; got {successes} of {trials}")
    if successes == 0:
        return 0.0
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = (lo + hi) / 2
        if pass_probability(successes, trials, mid) < 1 - confidence:
            lo = mid
        else:
            hi = mid
    return lo


def k_of_n(n: int, p: float, target: float = PASS_TARGET) -> int:
    """The largest ``k`` such that ``n`` runs, each succeeding with probability ``p``, reach
    ``k`` successes with probability >= ``target`` (0 when even one success is not that sure).
    """
    if n < 1:
        raise ValueError(f"n must be >= 1; got {n}")
    return max((k for k in range(n + 1) if pass_probability(k, n, p) >= target), default=0)


def attempts_needed(p: float, target: float = PASS_TARGET) -> int:
    """How many seeds a "first success among up to m seeds" check must allow, so that runs
    that each succeed with probability ``p`` pass it with probability >= ``target``.

    A capstone trains with a student's functions: a correct answer must pass on any machine,
    and a wrong one (which never learns) fails every seed.

    >>> attempts_needed(0.9)
    3
    >>> attempts_needed(1.0)
    1
    """
    if not 0.0 < p <= 1.0:
        raise ValueError(f"p must be in (0, 1]; got {p}")
    if p == 1.0:
        return 1
    return max(1, math.ceil(math.log(1 - target) / math.log(1 - p) - 1e-12))


@dataclass(frozen=True)
class Sweep:
    """A committed sweep: one claim's runs over seeds and CPU arithmetics.

    Attributes:
        name: the sweep's file name, without ``.json`` (``rlcourse/sweeps/NAME.json``).
        claim: what one run must do to count as a success, in words.
        runs: one dict a run, with ``seed``, ``cpu`` (a key of :data:`CPU_ARITHMETIC`),
            ``passed`` (bool), ``seconds`` and the run's measures under ``metrics``.
        machine: the machine the sweep ran on.
    """

    name: str
    claim: str
    runs: tuple[dict[str, Any], ...]
    machine: str

    @classmethod
    def load(cls, name: str) -> Sweep:
        """Read ``rlcourse/sweeps/NAME.json``."""
        path = resources.files("rlcourse") / "sweeps" / f"{name}.json"
        if not path.is_file():
            raise FileNotFoundError(f"no committed sweep named {name!r} (looked for {path})")
        data = json.loads(path.read_text())
        return cls(name=name, claim=data["claim"], runs=tuple(data["runs"]), machine=data["machine"])

    def where(self, passed: Callable[[dict[str, Any]], bool], claim: str) -> Sweep:
        """The same runs judged by another claim: ``passed`` maps a run's measures to success.

        >>> s = Sweep("x", "solves", ({"seed": 0, "cpu": "native", "passed": True, "metrics": {"gap": 0.7}},), "m")
        >>> s.where(lambda m: m["gap"] < 0.5, "ends within 0.5").successes
        0
        """
        runs = tuple({**r, "passed": bool(passed(r["metrics"]))} for r in self.runs)
        return Sweep(name=self.name, claim=claim, runs=runs, machine=self.machine)

    def with_metric(self, key: str, fn: Callable[[dict[str, Any]], float]) -> Sweep:
        """The same runs with one more measure, computed from each run's measures (a threshold
        read off a recorded evaluation curve, say)."""
        runs = tuple({**r, "metrics": {**r["metrics"], key: fn(r["metrics"])}} for r in self.runs)
        return Sweep(name=self.name, claim=self.claim, runs=runs, machine=self.machine)

    @property
    def distinct_runs(self) -> tuple[dict[str, Any], ...]:
        """The runs, counting once the runs of one seed whose measures are all equal (timings aside).

        Two CPU arithmetics can round a whole run identically (AVX2 and AVX-512 kernels often
        agree): such runs are one trajectory, not independent trials, and the binomial bound
        must not count them twice.
        """
        seen, out = set(), []
        for r in self.runs:
            key = (
                r["seed"],
                json.dumps({k: v for k, v in r["metrics"].items() if not k.endswith("_s")}, sort_keys=True),
            )
            if key not in seen:
                seen.add(key)
                out.append(r)
        return tuple(out)

    @property
    def trials(self) -> int:
        """Independent runs: :attr:`distinct_runs`."""
        return len(self.distinct_runs)

    @property
    def successes(self) -> int:
        return sum(bool(r["passed"]) for r in self.distinct_runs)

    @property
    def cpus(self) -> tuple[str, ...]:
        return tuple(c for c in CPU_ARITHMETIC if any(r["cpu"] == c for r in self.runs))

    @property
    def p_lo(self) -> float:
        """The lower confidence bound on one run's success probability."""
        return success_lower_bound(self.successes, self.trials)

    def k_of_n(self, n: int) -> int:
        """The k-of-n threshold for ``n`` runs that this sweep supports.

        Raises ``ValueError`` where the sweep supports no k >= 1: an assert of "0 of n" could
        not fail, so the claim needs a larger sweep, more runs, or another form.
        """
        k = k_of_n(n, self.p_lo)
        if k < 1:
            raise ValueError(
                f"sweep {self.name} ({self.successes}/{self.trials} successes, p >= {self.p_lo:.3f}) supports "
                f"no k-of-{n} claim at {PASS_TARGET:.1%}: extend the sweep or run more seeds"
            )
        return k

    def attempts(self) -> int:
        """Seeds a first-success check needs (:func:`attempts_needed` at this sweep's bound)."""
        if self.successes == 0:
            raise ValueError(f"sweep {self.name}: no run succeeded, so no number of attempts is enough")
        return attempts_needed(self.p_lo)

    def pooled_lower_bound(self, successes: str = "successes", trials: str = "trials") -> float:
        """For a sweep whose runs each count many trials (episodes of one checkpoint, say): the
        lower confidence bound on one trial's success probability, from the trials of every run
        pooled per CPU arithmetic, and the smallest over the arithmetics."""
        return min(
            success_lower_bound(int(sum(self.metric(successes, c))), int(sum(self.metric(trials, c))))
            for c in self.cpus
        )

    def margin(self, key: str, bound: float, larger_is_better: bool = False) -> float:
        """The factor by which the sweep's worst run met ``bound`` on measure ``key``.

        Raises ``ValueError`` unless every run succeeded and the factor is at least
        :data:`MARGIN`: a one-run assert of the bound then has the sweep behind it.
        """
        values = self.metric(key)
        worst = min(values) if larger_is_better else max(values)
        factor = (worst / bound) if larger_is_better else (bound / worst if worst > 0 else math.inf)
        if self.successes < self.trials or factor < MARGIN:
            raise ValueError(
                f"sweep {self.name}: {self.successes}/{self.trials} runs succeeded, worst {key} {worst:g} against the "
                f"bound {bound:g} (factor {factor:.2f}, {MARGIN} needed): no margin for a one-run claim"
            )
        return factor

    def metric(self, key: str, cpu: str | None = None, distinct: bool = False) -> list[float]:
        """One measure over the sweep's runs (those of one CPU arithmetic, if given; the
        :attr:`distinct_runs` only, if ``distinct``)."""
        runs = self.distinct_runs if distinct else self.runs
        return [float(r["metrics"][key]) for r in runs if cpu is None or r["cpu"] == cpu]

    def summary(self, n: int | None = None) -> str:
        """One line for a notebook: the sweep's count, the bound, and k of n if asked."""
        by_cpu = ", ".join(
            f"{c} {sum(r['passed'] for r in self.runs if r['cpu'] == c)}/{sum(r['cpu'] == c for r in self.runs)}"
            for c in self.cpus
        )
        line = (
            f"sweep {self.name}: {self.successes}/{self.trials} distinct runs succeeded ({by_cpu}); "
            f"one run succeeds with p >= {self.p_lo:.3f} ({SWEEP_CONFIDENCE:.0%} confidence)"
        )
        if n is not None:
            k = self.k_of_n(n)
            line += f"; so {k} of {n} pass with probability {pass_probability(k, n, self.p_lo):.4f}"
        return line
