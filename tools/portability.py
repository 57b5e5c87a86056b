"""Every notebook and the capstone tests under each emulated CPU arithmetic, as one table.

A lecture's learning claims must hold on a student's laptop, whose CPU makes torch, MKL and
oneDNN pick other kernels than this machine's. This tool runs, for each arithmetic of
``rlcourse.blocks.claims.CPU_ARITHMETIC`` (native, avx2, default), every notebook of
``notebooks/`` and ``solutions/`` cell by cell (nbval, as ``make test`` does) and the test
that grades each solution notebook (its capstone included) and the unit tests that train an
agent (``LEARNING_TESTS``), then prints one row a (notebook or test, arithmetic): passed or
failed cells, and seconds.

    python tools/portability.py                       # all three, writes benchmarks/results/portability.md
    python tools/portability.py --cpus avx2 --jobs 2  # one arithmetic
    python tools/portability.py --other               # the variables of a non-native arithmetic
                                                      # for this CPU (make test uses them)
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rlcourse.blocks.claims import ARITHMETIC_VARIABLES, CPU_ARITHMETIC  # noqa: E402

CAPSTONE_TEST = "tests/test_course_solutions_grade.py"

#: The unit tests that train an agent or judge a trained one ("does it learn"): they run under each
#: arithmetic too (``make test`` runs them natively and under the other arithmetic).
LEARNING_TESTS = [
    "tests/test_l01_linear_sarsa.py::test_sarsa_learns_mountain_car",
    "tests/test_l02_online_q_network.py",
    "tests/test_l03_dqn_learning.py",
    "tests/test_l04_reinforce.py::test_reinforce_with_baseline_learns_cartpole_quickly",
    "tests/test_l05_actor_critic.py::test_a2c_learns_cartpole",
    "tests/test_l05_actor_critic.py::test_one_step_actor_critic_learns_a_little",
    "tests/test_l06_ppo.py::test_ppo_learns_cartpole",
    "tests/test_l06_trpo.py::test_trpo_learns_cartpole",
    "tests/test_l07_learning.py",
    "tests/test_l09_checkpoint.py",
    "tests/test_l10_policy.py::test_shipped_checkpoint_has_learned",
]


def other_arithmetic() -> str:
    """The arithmetic ``make test`` runs the notebooks and capstones under: AVX2 kernels where torch
    would use AVX-512 ones, else torch's non-vectorised kernels (``make portability`` runs all three)."""
    import platform

    import torch

    if platform.machine().lower() not in ("x86_64", "amd64"):
        return "default"  # Arm (Apple silicon, Graviton): the x86 capabilities do not apply
    return "avx2" if torch.backends.cpu.get_cpu_capability().lower().startswith("avx512") else "default"


def _rows(xml: Path) -> dict[str, list[float]]:
    """Per notebook (nbval's cells) or per test: [passed, failed, seconds], from a JUnit file."""
    rows: dict[str, list[float]] = defaultdict(lambda: [0, 0, 0.0])
    for case in ET.parse(xml).iter("testcase"):
        classname = case.get("classname", "")
        if classname.endswith(".ipynb"):
            key = classname.replace(".", "/", 1)  # "notebooks.03_dqn.ipynb"
        elif classname.endswith("test_course_solutions_grade"):
            key = classname.replace(".", "/") + ".py::" + case.get("name", "").split("[")[-1].rstrip("]")
        else:
            key = classname.replace(".", "/") + ".py (its learning tests)"
        if any(child.tag == "skipped" for child in case):
            continue
        bad = any(child.tag in ("failure", "error") for child in case)
        rows[key][1 if bad else 0] += 1
        rows[key][2] += float(case.get("time", 0.0))
    return dict(rows)


def _pytest(cpu: str, targets: list[str], jobs: int, nbval: bool) -> dict[str, list[float]]:
    """Run pytest under one arithmetic; per file: [passed, failed, seconds]."""
    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "junit.xml"
        cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", "-n", str(jobs)]
        cmd += ["--dist", "loadfile", f"--junitxml={xml}"]
        if nbval:
            cmd += ["--nbval-lax", "--nbval-kernel-name", "rlcourse", "--nbval-cell-timeout", "600"]
            cmd += ["-o", "testpaths="]
        env = {**os.environ, **CPU_ARITHMETIC[cpu]}
        for key in set(ARITHMETIC_VARIABLES) - set(CPU_ARITHMETIC[cpu]):
            env.pop(key, None)  # "native" means none of them set
        subprocess.run(cmd + targets, cwd=ROOT, env=env, check=False)
        keep = ROOT / "test-output" / f"portability-{cpu}-{'notebooks' if nbval else 'tests'}.xml"
        keep.parent.mkdir(exist_ok=True)
        shutil.copy(xml, keep)  # so that a later run can merge it (--junit)
        return _rows(xml)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cpus", default=",".join(CPU_ARITHMETIC))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "portability.md")
    ap.add_argument("--other", action="store_true", help="print a non-native arithmetic's variables and exit")
    ap.add_argument("--learning-tests", action="store_true", help="print the learning tests' ids and exit")
    ap.add_argument(
        "--junit",
        action="append",
        default=[],
        metavar="ARITHMETIC=FILE",
        help="add the results of a run made elsewhere (make test writes test-output/notebooks.xml)",
    )
    args = ap.parse_args()
    if args.other:
        print(" ".join(f"{k}={v}" for k, v in CPU_ARITHMETIC[other_arithmetic()].items()))
        return
    if args.learning_tests:
        print(" ".join(LEARNING_TESTS))
        return
    cpus = [c for c in args.cpus.split(",") if c]  # --cpus "" with --junit: only merge
    unknown = set(cpus) - set(CPU_ARITHMETIC)
    if unknown:
        sys.exit(f"unknown arithmetic {sorted(unknown)}; choose from {sorted(CPU_ARITHMETIC)}")
    notebooks = sorted(
        str(p.relative_to(ROOT)) for d in ("notebooks", "solutions") for p in (ROOT / d).glob("*.ipynb")
    )
    table: dict[tuple[str, str], list[float]] = {}
    started = time.perf_counter()
    for cpu in cpus:
        for key, row in _pytest(cpu, notebooks, args.jobs, nbval=True).items():
            table[key, cpu] = row
        for key, row in _pytest(cpu, [CAPSTONE_TEST, *LEARNING_TESTS], args.jobs, nbval=False).items():
            table[key, cpu] = row
    for item in args.junit:
        cpu, _, path = item.partition("=")
        if cpu not in CPU_ARITHMETIC or not Path(path).is_file():
            sys.exit(f"--junit wants ARITHMETIC=FILE with an existing file; got {item!r}")
        for key, row in _rows(Path(path)).items():
            if not key.startswith("exercises/"):  # the table covers notebooks/, solutions/ and the tests
                table[key, cpu] = row
        cpus.append(cpu)
    import torch

    lines = [
        "| notebook or test | " + " | ".join(c for c in CPU_ARITHMETIC if c in cpus) + " |",
        "|---|" + "---|" * len(set(cpus)),
    ]
    for key in sorted({k for k, _ in table}):
        cells = []
        for cpu in (c for c in CPU_ARITHMETIC if c in cpus):
            if (key, cpu) not in table:
                cells.append("-")
                continue
            ok, bad, secs = table[key, cpu]
            cells.append(
                f"pass, {secs:.0f} s"
                if bad == 0
                else f"**FAIL** ({int(bad)} of {int(ok + bad)}), {secs:.0f} s"
            )
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    failed = sorted({f"{k} ({c})" for (k, c), row in table.items() if row[1]})
    head = (
        f"Measured on {os.cpu_count()} cores, torch {torch.__version__}, native capability "
        f"{torch.backends.cpu.get_cpu_capability()}, {args.jobs} workers; {time.perf_counter() - started:.0f} s in all."
    )
    text = head + "\n\n" + "\n".join(lines) + "\n"
    print(text)
    if set(cpus) == set(CPU_ARITHMETIC):
        args.out.write_text(text)
    if failed:
        sys.exit("failed: " + ", ".join(failed))


if __name__ == "__main__":
    main()
