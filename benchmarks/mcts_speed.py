"""MCTS simulations per second for lecture 09 (not part of ``make test``).

    .venv/bin/python benchmarks/mcts_speed.py --out benchmarks/results/mcts/report.md

For tic-tac-toe and Connect Four, from the empty board, on one torch thread:

- UCT with random rollouts, one search;
- PUCT with a network, one search (one network call per simulation);
- PUCT with a network, 64 searches at once (one network call per simulation round for
  all 64 trees: the batched leaf evaluation of self-play and of the lecture's matches);
- the same 64 searches with proofs (``MCTSConfig.prove``: a look at the next move per leaf).

The networks are the ones the lecture plays with: tic-tac-toe's MLP (two layers of 128,
untrained: the speed does not depend on the weights) and the committed Connect Four
checkpoint (three 3x3 convolutions of 32 channels, then 128 units). Each number is the
median of ``--repeats`` timings. Prints a Markdown table and writes it to ``--out``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable
from importlib.resources import files
from pathlib import Path

import numpy as np
import torch

from rlcourse.algos import alphazero as az
from rlcourse.algos.mcts import MCTSConfig, puct_search, uct_search
from rlcourse.blocks.seeding import one_torch_thread
from rlcourse.envs.games import ConnectFour, Game, TicTacToe


def rate(run: Callable[[], int], repeats: int) -> float:
    """Median simulations per second of ``run`` (which returns how many it did)."""
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        n = run()
        rates.append(n / (time.perf_counter() - start))
    return float(np.median(rates))


def measure(game: Game, net: az.PolicyValueNet, repeats: int) -> dict[str, float]:
    s0, evaluate, rng = game.initial(), az.net_evaluator(game, net), np.random.default_rng(0)
    one, batched = 800, 100

    def uct() -> int:
        uct_search(game, s0, one, rng)
        return one

    def puct_one() -> int:
        puct_search(game, [s0], evaluate, MCTSConfig(n_sims=one))
        return one

    def puct_batched(prove: bool) -> Callable[[], int]:
        def run() -> int:
            puct_search(game, [s0] * 64, evaluate, MCTSConfig(n_sims=batched, prove=prove))
            return 64 * batched

        return run

    return {
        "UCT, random rollouts": rate(uct, repeats),
        "PUCT + network, one search": rate(puct_one, repeats),
        "PUCT + network, 64 searches batched": rate(puct_batched(False), repeats),
        "the same, with proofs": rate(puct_batched(True), repeats),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=21)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    ttt = TicTacToe()
    torch.manual_seed(0)
    ttt_net = az.PolicyValueNet(ttt.encode(ttt.initial()).size, ttt.n_actions, (128, 128)).eval()
    c4_net, c4, _ = az.load_checkpoint(files("rlcourse") / "checkpoints" / "connect_four.pt")
    assert isinstance(c4, ConnectFour)
    with one_torch_thread():
        rows = {
            "tic-tac-toe": measure(ttt, ttt_net, args.repeats),
            "Connect Four": measure(c4, c4_net, args.repeats),
        }
    cols = list(next(iter(rows.values())))
    lines = [
        f"MCTS simulations per second from the empty board, one torch thread, median of {args.repeats} "
        f"(`benchmarks/mcts_speed.py`; {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end):",
        "",
        "| game | " + " | ".join(cols) + " |",
        "|---" * (len(cols) + 1) + "|",
    ]
    lines += [f"| {g} | " + " | ".join(f"{r[c]:,.0f}" for c in cols) + " |" for g, r in rows.items()]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
