"""The interface every lecture-09 game implements, and the state both games share."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class GameState(NamedTuple):
    """A position, always seen from the player to move (the canonical form).

    Attributes:
        me: bitboard of the stones of the player to move.
        opp: bitboard of the opponent's stones.
        ply: moves played so far; the first player moves at even plies.
        lost: True when the opponent's last move completed a line: the player to move has
            lost and the game is over.
    """

    me: int
    opp: int
    ply: int
    lost: bool


class Game:
    """A two-player zero-sum game with alternating moves, in the mover's view.

    Subclasses set ``name``, ``n_actions`` and ``board_shape`` and implement the methods
    below; all of them are pure functions of immutable :class:`GameState` values, so a
    search may keep states in a tree and hash them in a table.
    """

    name: str = "game"
    n_actions: int = 0
    board_shape: tuple[int, int] = (0, 0)

    def initial(self) -> GameState:
        """The empty board, first player to move."""
        return GameState(0, 0, 0, False)

    def legal_actions(self, s: GameState) -> list[int]:
        """The actions the player to move may take (empty when ``s`` is terminal)."""
        raise NotImplementedError

    def apply(self, s: GameState, a: int) -> GameState:
        """The position after the player to move plays ``a``, seen by the next mover."""
        raise NotImplementedError

    def is_full(self, s: GameState) -> bool:
        """Whether no empty cell is left."""
        raise NotImplementedError

    def terminal_value(self, s: GameState) -> float | None:
        """None if the game goes on, else its outcome for the player to move: -1 loss, 0 draw.

        The player to move can never have just won: only the previous mover can complete a
        line, so a terminal value is never +1.
        """
        if s.lost:
            return -1.0
        if self.is_full(s):
            return 0.0
        return None

    def win_in_one(self, s: GameState) -> int | None:
        """The first legal action that completes a line for the player to move, or None."""
        for a in self.legal_actions(s):
            if self.apply(s, a).lost:
                return a
        return None

    def legal_mask(self, s: GameState) -> np.ndarray:
        """Boolean vector of length ``n_actions``, True at the legal actions."""
        mask = np.zeros(self.n_actions, dtype=bool)
        mask[self.legal_actions(s)] = True
        return mask

    def planes(self, s: GameState) -> np.ndarray:
        """Float32 array ``(2, rows, cols)``: the mover's stones, then the opponent's."""
        raise NotImplementedError

    def encode(self, s: GameState) -> np.ndarray:
        """The network's input: :meth:`planes` flattened to a float32 vector."""
        return self.planes(s).reshape(-1)

    def symmetries(self, planes: np.ndarray, pi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Every symmetric copy ``(planes', pi')`` of a training example, the identity first.

        A symmetry maps the board and the policy's actions together, and leaves the value
        unchanged; AlphaGo Zero used the 8 of the square board as data augmentation.
        """
        raise NotImplementedError

    def first_player_to_move(self, s: GameState) -> bool:
        """Whether the first player (X, or red) is to move."""
        return s.ply % 2 == 0

    def render(self, s: GameState) -> str:
        """The board as text, with the first player's stones as ``X`` and the second's as ``O``."""
        x, o = (s.me, s.opp) if self.first_player_to_move(s) else (s.opp, s.me)
        p = self.planes(GameState(x, o, 0, False))
        rows = []
        for r in range(self.board_shape[0]):
            rows.append(
                " ".join(
                    "X" if p[0, r, c] else "O" if p[1, r, c] else "." for c in range(self.board_shape[1])
                )
            )
        return "\n".join(rows)

    def play(self, moves: list[int] | tuple[int, ...]) -> GameState:
        """The position after ``moves`` from the empty board (raises on an illegal move)."""
        s = self.initial()
        for a in moves:
            if self.terminal_value(s) is not None:
                raise ValueError(f"move {a} after the game ended at {s}")
            if a not in self.legal_actions(s):
                raise ValueError(f"move {a} is illegal in\n{self.render(s)}\nlegal: {self.legal_actions(s)}")
            s = self.apply(s, a)
        return s
