"""Lecture 09: the committed Connect Four checkpoint loads, is small, beats pure UCT and finds wins."""

from __future__ import annotations

import json
from importlib.resources import files

import numpy as np
import pytest

from rlcourse.algos import alphazero as az
from rlcourse.algos.game_solvers import ConnectFourSolver, winning_positions
from rlcourse.blocks.claims import Sweep, k_of_n
from rlcourse.blocks.seeding import one_torch_thread

CKPT = files("rlcourse") / "checkpoints" / "connect_four.pt"
N_SIMS = 50  # the simulations of the checkpoint's training, and of the lecture's checks


@pytest.fixture(scope="module")
def loaded():
    return az.load_checkpoint(CKPT)


def test_checkpoint_is_small_and_documented(loaded):
    net, game, cfg = loaded
    assert CKPT.stat().st_size < 1_000_000
    assert game.name == "connect_four" and net.n_actions == 7 and cfg["n_sims"] == N_SIMS
    meta = json.loads((files("rlcourse") / "checkpoints" / "connect_four.json").read_text())
    assert "tools/train_alphazero.py" in meta["command"] and meta["seed"] == cfg["seed"]
    assert (
        meta["iterations"] == cfg["n_iters"]
        and meta["self_play_games"] == cfg["n_iters"] * cfg["games_per_iter"]
    )


def test_checkpoint_beats_uct_with_equal_simulations(loaded):
    net, game, _ = loaded
    with one_torch_thread():
        r = az.play_games(
            game,
            az.search_policy(game, net, N_SIMS),
            az.uct_policy(game, N_SIMS, np.random.default_rng(3)),
            8,
        )
    # The lecture measures 40 games; 8 keep this test cheap. It wins more than it loses.
    assert (r == 1).sum() > (r == -1).sum(), r


def test_checkpoint_finds_the_winning_move_near_the_end(loaded):
    # The lecture's claim, on 200 other positions than the lecture's (rng 2, not 1) and than the
    # sweep's (rng 3-5): with proofs and AlphaZero's 800 simulations the agent plays a winning move
    # in at least 90% and at least the sweep's k of 200.
    net, game, _ = loaded
    tests = winning_positions(ConnectFourSolver(), 200, np.random.default_rng(2))
    with one_torch_thread():
        moves = az.search_policy(game, net, 800, prove=True)([s for s, _ in tests])
    hits = sum(a in w for a, (_, w) in zip(moves, tests, strict=True))
    k = k_of_n(len(tests), Sweep.load("l09_c4_endgame").pooled_lower_bound("hits", "positions"))
    assert hits >= 0.9 * len(tests) and hits >= k, (hits, k)
