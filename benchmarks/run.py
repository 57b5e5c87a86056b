"""The benchmark: rlcourse's agents beside Stable-Baselines3, and the course's running time.

    make bench                                   # everything, 5 seeds
    python benchmarks/run.py --pairs dqn --seeds 5 --out bench-out
    python benchmarks/run.py --no-agents --suite   # only the course's times (make test)

For each pair and seed, ours and the peer run alternately, each in a fresh process, on
the same task and env-step budget. Every ``eval_every`` steps the course's evaluation
harness (``rlcourse.blocks.evaluation.EvaluationHarness``, the one lecture 03 uses) runs
the current greedy policy for ``eval_episodes`` episodes (evaluation seeds fixed by the
step, the same for both); its time is excluded from the training time. A run is solved
when the greedy mean meets the pair's threshold at two consecutive evaluations, and the
time to solve is the training time at the second. Written to ``--out``: ``results.json``,
``results.csv``, ``report.md`` (the tables) and ``return_vs_time.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from pairs import PAIRS, Pair  # noqa: E402

EVAL_SEED = 10_000
TARGET_RATIO = 0.5


def run_one(pair: Pair, impl: str, seed: int, steps: int, stop_at_solve: bool) -> dict[str, Any]:
    """Train one agent in this process and measure it (called in a fresh process).

    The course's evaluation harness does the evaluating, timing and solve criterion, for
    ours and the peer alike (the same one lecture 03's notebooks use).
    """
    from rlcourse.blocks.evaluation import EvaluationHarness

    harness = EvaluationHarness(
        pair.env_id,
        pair.solve_return,
        n_episodes=pair.eval_episodes,
        seed=EVAL_SEED,
        stop=stop_at_solve,
    )
    train = pair.ours if impl == "ours" else pair.peer
    train(pair.env_id, steps, seed, harness, pair.eval_every)
    wall, cpu = harness.training_time()
    final = harness.returns[-1] if harness.returns else float("nan")
    return {
        "pair": pair.name,
        "impl": impl,
        "seed": seed,
        "steps": steps,
        "train_wall_s": round(wall, 3),
        "train_cpu_s": round(cpu, 3),
        "eval_wall_s": round(harness.eval_wall_s, 3),
        "solved_steps": harness.solved_step,
        "solved_wall_s": None if harness.solved_s is None else round(harness.solved_s, 3),
        "solved_cpu_s": None if harness.solved_cpu_s is None else round(harness.solved_cpu_s, 3),
        "final_greedy_return": final,
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        # rounded like the totals above (rounding keeps their order: no curve time exceeds the total)
        "curve": [
            (step, round(t, 3), g)
            for step, t, g in zip(harness.steps, harness.train_s, harness.returns, strict=True)
        ],
    }


def run_in_fresh_process(pair: str, impl: str, seed: int, steps: int, stop: bool) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "_one", pair, impl, str(seed), str(steps), str(int(stop))]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if done.returncode != 0:
        raise RuntimeError(f"{impl} {pair} seed {seed} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def agent_table(runs: list[dict[str, Any]], pair: Pair) -> str:
    """A Markdown table per seed: time to solve for ours and the peer, and their ratio."""
    by = {(r["impl"], r["seed"]): r for r in runs if r["pair"] == pair.name}
    seeds = sorted({s for _, s in by})
    lines = [
        f"**{pair.name} on {pair.env_id}** ({pair.steps} env steps; solved = greedy mean >= "
        f"{pair.solve_return:g} over {pair.eval_episodes} episodes at two consecutive evaluations, "
        f"checked every {pair.eval_every} steps; evaluation time excluded)",
        "",
        "| seed | ours: solve (s / steps) | peer: solve (s / steps) | ours/peer | ours final | peer final "
        "| ours train wall / CPU (s) | peer train wall / CPU (s) | peak MB ours / peer |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    ratios = []
    for s in seeds:
        o, p = by.get(("ours", s)), by.get(("peer", s))
        if not (o and p):
            continue
        ratio = None
        if o["solved_wall_s"] is not None and p["solved_wall_s"] is not None:
            ratio = o["solved_wall_s"] / p["solved_wall_s"]
            ratios.append(ratio)

        def solve(r: dict[str, Any]) -> str:
            return (
                f"{r['solved_wall_s']:.1f} / {r['solved_steps']}"
                if r["solved_wall_s"] is not None
                else "not solved"
            )

        lines.append(
            f"| {s} | {solve(o)} | {solve(p)} | {f'{ratio:.2f}' if ratio is not None else '-'} | "
            f"{o['final_greedy_return']:.1f} | {p['final_greedy_return']:.1f} | "
            f"{o['train_wall_s']:.1f} / {o['train_cpu_s']:.1f} | {p['train_wall_s']:.1f} / {p['train_cpu_s']:.1f} | "
            f"{o['peak_rss_mb']:.0f} / {p['peak_rss_mb']:.0f} |"
        )
    n_o = sum(by[("ours", s)]["solved_wall_s"] is not None for s in seeds if ("ours", s) in by)
    n_p = sum(by[("peer", s)]["solved_wall_s"] is not None for s in seeds if ("peer", s) in by)
    lines.append("")
    if ratios:
        median = statistics.median(ratios)
        verdict = "met" if median <= TARGET_RATIO else "NOT met"
        lines.append(
            f"Median ours/peer time to solve: **{median:.2f}** over {len(ratios)} seeds where both solved "
            f"(target <= {TARGET_RATIO}: {verdict}). Solved: ours {n_o}/{len(seeds)}, peer {n_p}/{len(seeds)}."
        )
    else:
        lines.append(f"No seed where both solved. Solved: ours {n_o}/{len(seeds)}, peer {n_p}/{len(seeds)}.")
    return "\n".join(lines)


def plot(runs: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({r["pair"] for r in runs})
    fig, axes = plt.subplots(1, len(names), figsize=(6 * len(names), 4), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        for r in (r for r in runs if r["pair"] == name):
            t = [c[1] for c in r["curve"]]
            g = [c[2] for c in r["curve"]]
            color = "tab:blue" if r["impl"] == "ours" else "tab:orange"
            ax.plot(t, g, color=color, alpha=0.7, label=f"{'rlcourse' if r['impl'] == 'ours' else 'SB3'}")
        handles, labels = ax.get_legend_handles_labels()
        unique = dict(zip(labels, handles, strict=True))
        ax.legend(unique.values(), unique.keys())
        ax.set(
            xlabel="training wall time (s)",
            ylabel="greedy mean return",
            title=f"{name}: {PAIRS[name].env_id}",
        )
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def notebook_times(paths: list[Path], timeout: int = 900) -> list[tuple[str, float, str]]:
    """Execute each notebook with nbclient in the course kernel and time it."""
    import nbclient
    import nbformat

    rows = []
    for path in paths:
        nb = nbformat.read(path, as_version=4)
        client = nbclient.NotebookClient(
            nb, kernel_name="rlcourse", timeout=timeout, allow_errors=path.parent.name == "exercises"
        )
        start = time.perf_counter()
        status = "ok"
        try:
            client.execute(cwd=str(path.parent))
        except Exception as exc:  # a failing notebook is reported, the others still timed
            status = f"failed: {type(exc).__name__}"
        rows.append((str(path.relative_to(ROOT)), time.perf_counter() - start, status))
    return rows


def suite_time() -> tuple[float, int, list[str]]:
    """Run the whole `make test`; its time, exit code, and the notebook times it printed."""
    start = time.perf_counter()
    done = subprocess.run(["make", "test"], cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    lines = done.stdout.splitlines()
    notebook_lines = []
    if any("notebook execution times" in line for line in lines):
        i = next(i for i, line in enumerate(lines) if "notebook execution times" in line)
        for line in lines[i + 1 :]:
            if not line.strip() or line.startswith("="):
                break
            notebook_lines.append(line.strip())
    return seconds, done.returncode, notebook_lines


def machine() -> str:
    import torch

    from rlcourse.blocks.claims import cpu_name

    return (
        f"{cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}, torch {torch.__version__}"
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_one":
        name, impl, seed, steps, stop = argv[1:6]
        print(json.dumps(run_one(PAIRS[name], impl, int(seed), int(steps), stop == "1")))
        return 0
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--pairs", nargs="*", default=list(PAIRS), help="which pairs (default: all)")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=None, help="override every pair's step budget")
    parser.add_argument("--stop-at-solve", action="store_true", help="end each run once it is solved")
    parser.add_argument("--no-agents", action="store_true", help="skip the agent comparison")
    parser.add_argument("--notebooks", action="store_true", help="time every notebook")
    parser.add_argument("--suite", action="store_true", help="time the whole `make test`")
    parser.add_argument("--out", default="bench-out")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sections = [f"Machine: {machine()}. Command: `python benchmarks/run.py {' '.join(argv)}`."]
    runs: list[dict[str, Any]] = []
    if not args.no_agents:
        for name in args.pairs:
            pair = PAIRS[name]
            for seed in range(args.seeds):
                for impl in ("ours", "peer"):  # alternately, so that drifts in load hit both
                    run = run_in_fresh_process(name, impl, seed, args.steps or pair.steps, args.stop_at_solve)
                    print(
                        f"{name} {impl} seed {seed}: solved at {run['solved_wall_s']} s / {run['solved_steps']} "
                        f"steps, final {run['final_greedy_return']:.1f}",
                        flush=True,
                    )
                    runs.append(run)
            sections.append(agent_table(runs, pair))
        (out / "results.json").write_text(json.dumps(runs, indent=1))
        with open(out / "results.csv", "w", newline="") as f:
            fields = [k for k in runs[0] if k != "curve"] if runs else []
            writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(runs)
        if runs:
            plot(runs, out / "return_vs_time.png")
    if args.notebooks:
        paths = sorted(p for d in ("notebooks", "solutions", "exercises") for p in (ROOT / d).glob("*.ipynb"))
        rows = notebook_times(paths)
        table = ["| notebook | seconds | status |", "|---|---|---|"]
        table += [f"| {p} | {t:.1f} | {s} |" for p, t, s in rows]
        sections.append("**Notebook execution times** (nbclient, one at a time)\n\n" + "\n".join(table))
    if args.suite:
        seconds, code, notebook_lines = suite_time()
        text = f"**`make test`**: {seconds:.0f} s (exit code {code}), 2 pytest workers."
        if notebook_lines:
            text += (
                " Notebook times inside it (nbval, two at a time):\n\n```\n"
                + "\n".join(notebook_lines)
                + "\n```"
            )
        sections.append(text)
    report = "\n\n".join(sections) + "\n"
    (out / "report.md").write_text(report)
    print(report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
