"""Train the Connect Four AlphaZero checkpoint that lecture 09 loads.

The command that made ``rlcourse/checkpoints/connect_four.pt``::

    .venv/bin/python tools/train_alphazero.py --iters 120 --seed 0

It saves the checkpoint (and ``connect_four.json``: command, seed, iterations, wall time)
after every iteration, so a run stopped early leaves the checkpoint of its last finished
iteration; the first ``k`` iterations do not depend on ``--iters``, so that checkpoint is
the one ``--iters k`` makes. Training is single-threaded (one torch thread) and gives the
same weights, bit for bit, from the same seed: the committed run (120 iterations, 7,680
self-play games) took 46 minutes on one core of a 2-core machine.

The network reads the board with three 3x3 convolutions of 32 channels before one fully
connected layer of 128: the same small filters spot a line of stones anywhere on the board.
An MLP of two layers of 256 on the flattened board, trained the same way, played clearly
worse (lecture 09 says how the checkpoint is checked).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

from rlcourse.algos.alphazero import AlphaZeroConfig, save_checkpoint, train
from rlcourse.blocks.seeding import one_torch_thread
from rlcourse.envs.games import ConnectFour

CHECKPOINTS = Path(__file__).resolve().parents[1] / "rlcourse" / "checkpoints"

#: The Connect Four run: 64 parallel self-play games of 50 simulations per move, a small
#: convolutional network.
CONNECT_FOUR = AlphaZeroConfig(
    games_per_iter=64,
    n_sims=50,
    dirichlet_alpha=1.0,
    temp_moves=8,
    buffer_size=120_000,
    batch_size=256,
    updates_per_iter=100,
    lr=1e-3,
    c_l2=1e-4,
    hidden=(128,),
    channels=(32, 32, 32),
)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iters", type=int, default=120, help="self-play/training iterations")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=CHECKPOINTS / "connect_four.pt")
    args = parser.parse_args(argv)
    cfg = replace(CONNECT_FOUR, n_iters=args.iters, seed=args.seed)
    game = ConnectFour()
    command = "python tools/train_alphazero.py " + " ".join(sys.argv[1:] if argv is None else argv)
    start = time.perf_counter()

    def checkpoint(it: int, net, log) -> None:
        save_checkpoint(args.out, net, game, cfg)
        meta = {
            "command": command,
            "seed": args.seed,
            "iterations": it + 1,
            "self_play_games": (it + 1) * cfg.games_per_iter,
            "wall_time_s": round(time.perf_counter() - start, 1),
            "last_loss": round(log.loss[-1], 4),
            "last_self_play_draw_rate": log.draw_rate[-1],
        }
        args.out.with_suffix(".json").write_text(json.dumps(meta, indent=2) + "\n")
        print(
            f"iter {it + 1}/{cfg.n_iters}  loss {log.loss[-1]:.3f}  first-player score "
            f"{log.first_player_score[-1]:+.2f}  draws {log.draw_rate[-1]:.2f}  "
            f"replay {log.examples[-1]}  {meta['wall_time_s']:.0f} s",
            flush=True,
        )

    with one_torch_thread():
        train(game, cfg, callback=checkpoint)


if __name__ == "__main__":
    main()
