"""Lecture 09: the MCTS math (PUCT, c(s), the negamax backup, root noise, visit policies) and searches."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlcourse.algos.mcts import (
    MCTSConfig,
    best_actions,
    exploration_rate,
    mix_dirichlet_noise,
    negamax_backup,
    puct_score,
    puct_search,
    uct_search,
    uniform_evaluator,
    visit_policy,
)
from rlcourse.envs.games import ConnectFour, TicTacToe


def test_puct_score_by_hand():
    # Q + c P sqrt(N) / (1 + N_a) with N = 9, c = 1.5: sqrt(9) = 3.
    q, p, n = np.array([0.2, -0.1, 0.0]), np.array([0.5, 0.3, 0.2]), np.array([4.0, 4.0, 0.0])
    expected = [0.2 + 1.5 * 0.5 * 3 / 5, -0.1 + 1.5 * 0.3 * 3 / 5, 0.0 + 1.5 * 0.2 * 3 / 1]
    np.testing.assert_allclose(puct_score(q, p, n, 9, 1.5), expected)
    # With N instead of sqrt(N) the third child would score 5.4, not 0.9.
    assert puct_score(q, p, n, 9, 1.5)[2] == pytest.approx(0.9)


def test_exploration_rate_is_alphazeros_c_of_s():
    assert exploration_rate(0) == pytest.approx(math.log(19653 / 19652) + 1.25)
    assert exploration_rate(19652) == pytest.approx(math.log((19652 * 2 + 1) / 19652) + 1.25)
    assert exploration_rate(100) < 1.26  # constant for the searches of this lecture


def test_negamax_backup_flips_sign_every_ply():
    np.testing.assert_array_equal(negamax_backup(0.5, 1), [-0.5])
    np.testing.assert_array_equal(negamax_backup(0.5, 4), [0.5, -0.5, 0.5, -0.5])
    assert negamax_backup(1.0, 0).shape == (0,)


def test_dirichlet_mixing_by_hand_and_only_at_the_root():
    p, eta = np.array([0.5, 0.5, 0.0]), np.array([0.2, 0.2, 0.6])
    np.testing.assert_allclose(mix_dirichlet_noise(p, eta, 0.25, True), [0.425, 0.425, 0.15])
    np.testing.assert_array_equal(mix_dirichlet_noise(p, eta, 0.25, False), p)
    with pytest.raises(ValueError):
        mix_dirichlet_noise(p, eta, 1.5, True)


def test_search_adds_noise_at_the_root_only():
    g = TicTacToe()
    roots = puct_search(g, [g.initial()], uniform_evaluator(g), MCTSConfig(n_sims=40, root_eps=1.0),
                        rng=np.random.default_rng(0))  # fmt: skip
    root = roots[0]
    assert not np.allclose(root.prior, 1 / 9)  # pure noise at the root
    children = [c for c in root.children if c is not None and c.expanded]
    assert children and all(np.allclose(c.prior, 1 / 8) for c in children)


def test_visit_policy_temperatures():
    n = np.array([1.0, 3.0, 0.0, 4.0])
    np.testing.assert_allclose(visit_policy(n, 1.0), [0.125, 0.375, 0.0, 0.5])
    np.testing.assert_allclose(visit_policy(n, 0.5), np.array([1, 9, 0, 16]) / 26)
    np.testing.assert_array_equal(visit_policy(n, 0.0), [0, 0, 0, 1])
    np.testing.assert_allclose(visit_policy(np.array([2.0, 2.0, 1.0]), 0.0), [0.5, 0.5, 0])
    assert np.isfinite(visit_policy(np.array([800.0, 799.0]), 1e-3)).all()  # no overflow
    with pytest.raises(ValueError):
        visit_policy(np.zeros(3), 1.0)


def test_uct_finds_the_win_and_the_block():
    g, rng = TicTacToe(), np.random.default_rng(0)
    win = g.play([0, 3, 1, 4])  # X wins at 2
    assert best_actions(g, [uct_search(g, win, 300, rng)]) == [2]
    block = g.play([0, 4, 1])  # O must block at 2
    assert best_actions(g, [uct_search(g, block, 2000, rng)]) == [2]
    root = uct_search(g, win, 2000, rng)
    assert root.value() > 0.9 and root.visits == 2000


def test_puct_finds_immediate_wins_with_no_knowledge():
    g = ConnectFour()
    s = g.play([0, 1, 0, 1, 0, 1])  # the first player completes column 0
    assert best_actions(g, puct_search(g, [s], uniform_evaluator(g), MCTSConfig(n_sims=50))) == [0]


def test_batched_search_equals_one_search_per_root():
    g = ConnectFour()
    states = [g.play([3]), g.play([3, 3, 2]), g.play([0, 6])]
    cfg, ev = MCTSConfig(n_sims=60), uniform_evaluator(g)
    together = puct_search(g, states, ev, cfg)
    for s, root in zip(states, together, strict=True):
        alone = puct_search(g, [s], ev, cfg)[0]
        np.testing.assert_array_equal(root.n, alone.n)
        np.testing.assert_allclose(root.w, alone.w)
        assert root.visits == 60


def test_custom_score_function_is_used():
    g = TicTacToe()

    def always_first(q, prior, n, n_parent, c):
        return -np.arange(len(q), dtype=float)  # the lowest-numbered legal action, always

    root = puct_search(g, [g.initial()], uniform_evaluator(g), MCTSConfig(n_sims=10), score_fn=always_first)[
        0
    ]
    assert root.n[0] == 10 and root.n[1:].sum() == 0


# ----------------------------------------------------------------------------- proofs (MCTS-Solver)


def _tree(root):
    """Every node of a search tree."""
    stack, out = [root], []
    while stack:
        node = stack.pop()
        out.append(node)
        stack.extend(ch for ch in node.children if ch is not None)
    return out


def _lying_evaluator(game, favoured):
    """Priors that put almost all mass on ``favoured(state)`` and values that always say "winning"."""

    def evaluate(states):
        priors = np.array([game.legal_mask(s) * 1e-3 for s in states])
        for row, s in zip(priors, states, strict=True):
            row[favoured(s)] = 1.0
        return priors / priors.sum(axis=1, keepdims=True), np.full(len(states), 0.9)

    return evaluate


def test_every_proof_in_the_tree_agrees_with_the_exact_solver():
    from rlcourse.algos.game_solvers import TicTacToeSolver

    g, solver, rng = TicTacToe(), TicTacToeSolver(), np.random.default_rng(0)
    n_proofs = 0
    for _ in range(20):
        s = g.initial()
        for _ in range(int(rng.integers(0, 5))):
            s = g.apply(s, int(rng.choice(g.legal_actions(s))))
        if g.terminal_value(s) is not None:
            continue
        root = puct_search(g, [s], uniform_evaluator(g), MCTSConfig(n_sims=300, prove=True))[0]
        for node in _tree(root):
            if node.proven is not None:
                n_proofs += 1
                assert node.proven == solver.value(node.state)
    assert n_proofs > 200  # the searches proved many positions, deep ones included


def test_proofs_reach_the_root_and_pick_the_winning_move():
    from rlcourse.algos.game_solvers import TicTacToeSolver

    g, solver = TicTacToe(), TicTacToeSolver()
    # X has 0 and 4, O has 1 and 8: X wins by 6 (threats at 3 and 2) or 3 (threats at 6 and 5)...
    s = g.play([0, 1, 4, 8])
    winning = [a for a, v in solver.action_values(s).items() if v == 1]
    assert 0 < len(winning) < len(g.legal_actions(s))
    root = puct_search(g, [s], uniform_evaluator(g), MCTSConfig(n_sims=400, prove=True))[0]
    assert root.proven == 1.0 and root.visits < 100  # solved, then no longer searched
    (won,) = [
        a for a, ch in zip(root.actions, root.children, strict=True) if ch is not None and ch.proven == -1.0
    ]
    assert won in winning and best_actions(g, [root], use_proofs=True) == [won]
    # The plain search keeps searching and only estimates the root's value.
    plain = puct_search(g, [s], uniform_evaluator(g), MCTSConfig(n_sims=400))[0]
    assert plain.proven is None and plain.visits == 400


def test_a_move_proved_to_lose_is_never_played_while_another_is_not():
    g = ConnectFour()
    # The second player to move; the first threatens to complete column 0 on top of 0, 0, 0.
    s = g.play([0, 6, 0, 6, 0])
    block = 0
    ev = _lying_evaluator(g, lambda st: 3)  # the priors ignore the threat
    root = puct_search(g, [s], ev, MCTSConfig(n_sims=60, prove=True))[0]
    for i, a in enumerate(root.actions):
        ch = root.children[i]
        if a != block and ch is not None:
            assert ch.proven == 1.0  # every other move lets the first player win at once
    assert best_actions(g, [root], use_proofs=True) == [block]
    # Without proofs the lying priors and values keep the search on column 3.
    assert best_actions(g, puct_search(g, [s], ev, MCTSConfig(n_sims=60))) == [3]


def test_a_root_with_a_win_in_one_is_solved_before_any_simulation():
    g = ConnectFour()
    s = g.play([0, 1, 0, 1, 0, 1])  # the first player completes column 0
    ev = _lying_evaluator(g, lambda st: 6)
    root = puct_search(g, [s], ev, MCTSConfig(n_sims=50, prove=True))[0]
    assert root.proven == 1.0 and root.visits == 0
    assert best_actions(g, [root], use_proofs=True) == [0]


def test_without_proofs_only_terminal_nodes_are_exact():
    g = ConnectFour()
    root = puct_search(g, [g.play([0, 1, 0, 1, 0])], uniform_evaluator(g), MCTSConfig(n_sims=200))[0]
    assert all((node.proven is None) == (node.terminal is None) for node in _tree(root))
