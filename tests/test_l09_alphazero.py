"""Lecture 09: AlphaZero's loss, replay, self-play and matches."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from rlcourse.algos.alphazero import (
    AlphaZeroConfig,
    PolicyValueNet,
    Replay,
    alphazero_loss,
    augment,
    load_checkpoint,
    outcome_probabilities_vs_random,
    outcomes_vs_solver,
    play_games,
    random_policy,
    save_checkpoint,
    self_play,
    train,
)
from rlcourse.algos.game_solvers import TicTacToeSolver
from rlcourse.blocks.seeding import one_torch_thread
from rlcourse.envs.games import ConnectFour, TicTacToe


def test_loss_by_hand():
    # Batch of two: (z - v)^2 = 0.25 and 1; -pi.log p = 1 and 0.5 * 0.2 + 0.5 * 0.8 = 0.5;
    # ||theta||^2 = 1 + 4 = 5 (added once, not per example), c = 0.01.
    z, v = torch.tensor([1.0, -1.0]), torch.tensor([0.5, 0.0])
    pi = torch.tensor([[1.0, 0.0], [0.5, 0.5]])
    logp = torch.tensor([[-1.0, -3.0], [-0.2, -0.8]])
    params = [torch.tensor([1.0]), torch.tensor([[2.0]])]
    expected = (0.25 + 1.0) / 2 + (1.0 + 0.5) / 2 + 0.01 * 5.0
    assert alphazero_loss(z, v, pi, logp, params, 0.01).item() == pytest.approx(expected)


def test_loss_matches_torch_losses():
    torch.manual_seed(0)
    net = PolicyValueNet(18, 9, (16,))
    x, z = torch.randn(7, 18), torch.tensor([1.0, -1, 0, 1, 1, -1, 0])
    pi = torch.softmax(torch.randn(7, 9), dim=-1)
    logits, v = net(x)
    got = alphazero_loss(z, v, pi, torch.log_softmax(logits, dim=-1), list(net.parameters()), 1e-3)
    l2 = sum((w**2).sum() for w in net.parameters())
    want = F.mse_loss(v, z) + F.cross_entropy(logits, pi) + 1e-3 * l2
    assert got.item() == pytest.approx(want.item(), rel=1e-6)


def test_replay_is_a_ring():
    r = Replay(3, 2, 2)
    r.add(np.arange(8.0).reshape(4, 2), np.ones((4, 2)) / 2, np.array([1.0, 2, 3, 4]))
    assert r.size == 3 and sorted(r.z.tolist()) == [2.0, 3.0, 4.0]


def test_augment_keeps_pairs_together():
    g = TicTacToe()
    x, pi = augment(g, g.planes(g.play([0])), np.eye(9)[8])
    assert x.shape == (8, 18) and pi.shape == (8, 9)
    for xi, pii in zip(x, pi, strict=True):
        stone = int(np.flatnonzero(xi[9:])[0])  # the opponent's plane: X's corner stone
        target = int(np.argmax(pii))
        assert stone + target == 8  # the corner and the opposite corner stay opposite


def test_self_play_records_consistent_examples():
    g = TicTacToe()
    cfg = AlphaZeroConfig(games_per_iter=6, n_sims=8, hidden=(16,))
    with one_torch_thread():
        planes, pis, zs, results = self_play(g, PolicyValueNet(18, 9, (16,)), cfg, np.random.default_rng(0))
    assert len(planes) == len(pis) == len(zs) and 5 * 6 <= len(zs) <= 9 * 6
    np.testing.assert_allclose([p.sum() for p in pis], 1.0)
    assert set(zs) <= {-1.0, 0.0, 1.0} and set(results) <= {-1.0, 0.0, 1.0}
    # Rebuild each game: stones grow by one per ply; z flips sign from one ply to the next.
    i = 0
    for r in results:
        n_plies = 0
        while i + n_plies < len(planes) and planes[i + n_plies].sum() == n_plies:
            n_plies += 1
        z_game = np.array(zs[i : i + n_plies])
        assert z_game[0] == r  # the first position's mover is the first player
        np.testing.assert_array_equal(z_game[1:], -z_game[:-1])
        i += n_plies
    assert i == len(planes)


def test_short_training_runs_and_lowers_the_loss():
    g = TicTacToe()
    cfg = AlphaZeroConfig(
        n_iters=3, games_per_iter=8, n_sims=4, updates_per_iter=20, batch_size=64, hidden=(32,)
    )
    with one_torch_thread():
        _, log = train(g, cfg)
    assert len(log.loss) == 3 and log.loss[-1] < log.loss[0]


def test_matches_and_the_solver_check():
    g, rng = TicTacToe(), np.random.default_rng(0)
    solver = TicTacToeSolver()
    perfect = lambda states: [solver.optimal_actions(s)[0] for s in states]  # noqa: E731
    r = play_games(g, perfect, random_policy(g, rng), 40)
    assert (r >= 0).all() and (r == 1).mean() > 0.5
    for first in (True, False):
        counts = outcomes_vs_solver(g, solver, perfect, first)
        assert counts[-1.0] == 0 and counts[1.0] == 0 and counts[0.0] > 0
    # The check can fail: a player that always takes the lowest free cell loses.
    lowest = lambda states: [g.legal_actions(s)[0] for s in states]  # noqa: E731
    assert outcomes_vs_solver(g, solver, lowest, True)[-1.0] > 0


def test_exact_probabilities_against_random():
    g, solver = TicTacToe(), TicTacToeSolver()
    perfect = lambda states: [solver.optimal_actions(s)[0] for s in states]  # noqa: E731
    first = outcome_probabilities_vs_random(g, perfect, True)
    assert sum(first.values()) == pytest.approx(1.0) and first[-1.0] == 0.0

    # An independent computation: the recursion P(win) = mean over the random player's moves.
    @functools.cache
    def p_win(s, agent_to_move):
        v = g.terminal_value(s)
        if v is not None:
            return float(v == -1.0 and not agent_to_move)
        if agent_to_move:
            return p_win(g.apply(s, perfect([s])[0]), False)
        return float(np.mean([p_win(g.apply(s, a), True) for a in g.legal_actions(s)]))

    assert first[1.0] == pytest.approx(p_win(g.initial(), True)) and 0.9 < first[1.0] < 1.0
    second = outcome_probabilities_vs_random(g, perfect, False)
    assert second[1.0] == pytest.approx(p_win(g.initial(), False))
    # A player who always takes the lowest free cell loses to random play sometimes.
    lowest = lambda states: [g.legal_actions(s)[0] for s in states]  # noqa: E731
    assert outcome_probabilities_vs_random(g, lowest, True)[-1.0] > 0


def test_convolutional_network_reads_the_board_and_round_trips(tmp_path):
    g = ConnectFour()
    torch.manual_seed(0)
    net = PolicyValueNet(84, 7, (16,), channels=(4, 4), board_shape=g.board_shape).eval()
    s = g.play([3, 3, 2])
    x = torch.from_numpy(np.stack([g.encode(s), g.encode(g.play([3]))]))
    logits, v = net(x)
    assert logits.shape == (2, 7) and v.shape == (2,) and (v.abs() < 1).all()
    # The unflattening is the planes' own layout: the first conv sees plane 0 as channel 0.
    conv = net.trunk[1]
    assert isinstance(conv, torch.nn.Conv2d) and conv.in_channels == 2
    planes = torch.from_numpy(g.planes(s))[None]
    np.testing.assert_allclose(net.trunk[:2](x[:1]).detach(), conv(planes).detach(), atol=1e-6)
    cfg = AlphaZeroConfig(hidden=(16,), channels=(4, 4))
    save_checkpoint(tmp_path / "c.pt", net, g, cfg)
    net2, g2, cfg2 = load_checkpoint(tmp_path / "c.pt")
    assert g2.name == g.name and tuple(cfg2["channels"]) == (4, 4)
    torch.testing.assert_close(net2(x), net(x))
    with pytest.raises(ValueError, match="rows, cols"):
        PolicyValueNet(84, 7, (16,), channels=(4,))
