"""Lecture 09: the rules of tic-tac-toe and Connect Four, and their symmetries, against hand cases."""

from __future__ import annotations

import numpy as np
import pytest

from rlcourse.envs.games import ConnectFour, GameState, TicTacToe
from rlcourse.envs.games.connect_four import four_in_a_row


def _random_positions(game, n, rng, max_plies=40):
    out = []
    for _ in range(n):
        s = game.initial()
        for _ in range(int(rng.integers(0, max_plies))):
            if game.terminal_value(s) is not None:
                break
            s = game.apply(s, int(rng.choice(game.legal_actions(s))))
        out.append(s)
    return out


def test_tictactoe_opening_and_alternation():
    g = TicTacToe()
    s = g.initial()
    assert g.legal_actions(s) == list(range(9)) and g.terminal_value(s) is None
    s1 = g.apply(s, 4)
    # The mover's view: after X plays the centre, O is to move and X's stone is the opponent's.
    assert s1 == GameState(0, 1 << 4, 1, False)
    assert 4 not in g.legal_actions(s1)
    assert s == g.initial()  # apply returns a new state


@pytest.mark.parametrize(
    "moves, line",
    [([0, 3, 1, 4, 2], "top row"), ([0, 1, 3, 2, 6], "left column"), ([0, 1, 4, 2, 8], "diagonal"),
     ([1, 2, 0, 4, 3, 6], "anti-diagonal, by O")],
)  # fmt: skip
def test_tictactoe_lines_end_the_game(moves, line):
    g = TicTacToe()
    assert g.terminal_value(g.play(moves[:-1])) is None, line
    s = g.play(moves)
    assert g.terminal_value(s) == -1.0 and g.legal_actions(s) == [], line


def test_tictactoe_full_board_draw():
    g = TicTacToe()
    s = g.play([0, 1, 2, 4, 3, 5, 7, 6, 8])  # X: 0 2 3 7 8, O: 1 4 5 6; no line
    assert g.terminal_value(s) == 0.0 and not s.lost


def test_tictactoe_illegal_move_is_refused():
    with pytest.raises(ValueError, match="illegal"):
        TicTacToe().play([4, 4])


def test_tictactoe_rotation_moves_board_and_policy_together():
    g = TicTacToe()
    planes = g.planes(g.play([0]))  # X in the top-left corner, seen by O as the opponent
    pi = np.eye(9)[1]  # all mass on the top edge
    copies = g.symmetries(planes, pi)
    assert len(copies) == 8
    np.testing.assert_array_equal(copies[0][0], planes)  # identity first
    # np.rot90 turns counter-clockwise: the top-left corner goes to the bottom-left (cell 6),
    # the top edge (cell 1) to the left edge (cell 3).
    p1, pi1 = copies[1]
    assert np.flatnonzero(p1[1].reshape(-1)).tolist() == [6] and np.flatnonzero(pi1).tolist() == [3]
    # An asymmetric position has 8 different images.
    asym = g.planes(g.play([0, 1]))
    assert len({c[0].tobytes() for c in g.symmetries(asym, pi)}) == 8


@pytest.mark.parametrize("game", [TicTacToe(), ConnectFour()], ids=lambda g: g.name)
def test_symmetries_map_legal_moves_onto_legal_moves(game):
    # A symmetry maps a position's legal moves onto the legal moves of the image; checked by
    # mapping the legal mask as if it were a policy and reading the image's empty cells.
    rng = np.random.default_rng(0)
    for s in _random_positions(game, 30, rng):
        if game.terminal_value(s) is not None:
            continue
        mask = game.legal_mask(s).astype(float)
        for planes, m in game.symmetries(game.planes(s), mask):
            occupied = planes.sum(axis=0)
            if game.name == "tictactoe":
                legal = occupied.reshape(-1) == 0
            else:
                legal = occupied[0] == 0  # a column is legal while its top cell is empty
            np.testing.assert_array_equal(m.astype(bool), legal)


def test_connect_four_stones_drop_and_columns_fill():
    g = ConnectFour()
    s = g.play([3])
    assert g.planes(s)[1, 5, 3] == 1 and g.planes(s).sum() == 1  # bottom row is row 5
    s = g.play([0] * 6)
    assert 0 not in g.legal_actions(s) and g.legal_actions(s) == [1, 2, 3, 4, 5, 6]
    with pytest.raises(ValueError, match="illegal"):
        g.play([0] * 7)


@pytest.mark.parametrize(
    "moves, line",
    [([0, 1, 0, 1, 0, 1, 0], "vertical"), ([0, 0, 1, 1, 2, 2, 3], "horizontal"),
     ([0, 1, 1, 2, 2, 3, 2, 3, 3, 6, 3], "diagonal up-right"),
     ([6, 5, 5, 4, 4, 3, 4, 3, 3, 0, 3], "diagonal up-left")],
)  # fmt: skip
def test_connect_four_lines(moves, line):
    g = ConnectFour()
    assert g.terminal_value(g.play(moves[:-1])) is None, line
    assert g.terminal_value(g.play(moves)) == -1.0, line


def test_connect_four_no_line_wraps_around_a_column():
    # Three stones at the top of column 0 and one at the bottom of column 1 are four
    # consecutive bits without the sentinel bit between columns.
    top_of_0 = (1 << 3) | (1 << 4) | (1 << 5)
    assert not four_in_a_row(top_of_0 | (1 << 7))
    assert four_in_a_row(top_of_0 | (1 << 2))


def test_connect_four_mirror():
    g = ConnectFour()
    planes = g.planes(g.play([0, 1]))
    (p0, pi0), (p1, pi1) = g.symmetries(planes, np.arange(7.0))
    np.testing.assert_array_equal(p1, g.planes(g.play([6, 5])))
    np.testing.assert_array_equal(pi1, np.arange(7.0)[::-1])


def test_connect_four_full_board_draw():
    g = ConnectFour()
    # Columns filled in pairs with the colours swapped every two rows: no four anywhere.
    moves = []
    for pair in ((0, 1), (2, 3), (4, 5)):
        moves += [pair[0], pair[1]] * 3 + [pair[1], pair[0]] * 3
    moves += [6] * 6
    s = g.play(moves[:-1])
    assert g.terminal_value(s) is None
    s = g.apply(s, 6)
    assert g.terminal_value(s) == 0.0


def test_win_in_one_finds_the_first_line_completing_move():
    cf, ttt = ConnectFour(), TicTacToe()
    assert cf.win_in_one(cf.play([0, 1, 0, 1, 0, 1])) == 0  # the first player completes column 0
    assert cf.win_in_one(cf.play([0, 1, 0, 1, 0])) is None  # the second player has no line yet
    assert ttt.win_in_one(ttt.play([0, 3, 1, 4])) == 2
    assert ttt.win_in_one(ttt.initial()) is None
