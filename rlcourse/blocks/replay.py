"""Experience replay: a uniform ring buffer, a sum tree, and prioritized replay on top of it.

All storage is preallocated NumPy arrays, so adding a transition is a few array writes
and sampling a batch is one fancy-indexing gather per field (no Python objects per
transition, no per-step tensor allocation).

Gymnasium >= 1.0 semantics: ``terminated`` (the MDP reached a terminal state: nothing to
bootstrap from) and ``truncated`` (a time limit cut the episode: the state still has a
value) are stored separately. The learner bootstraps unless ``terminated``.

A stored transition may be an n-step one: ``r`` is then the discounted reward sum of up
to n steps and ``n`` how many steps it spans, so the learner discounts the bootstrap by
gamma ** n (see :func:`rlcourse.blocks.returns.discounted_reward_sum`).

Actions are integer indices by default (DQN, ``Discrete`` spaces); continuous-control
learners (DDPG, TD3, SAC) store float vectors: pass ``action_shape`` and
``action_dtype``, or build the buffer from the env's spaces with
:meth:`ReplayBuffer.for_spaces`.
"""

from __future__ import annotations

from typing import Any, Self

import gymnasium as gym
import numpy as np


class ReplayBuffer:
    """A ring buffer of transitions (s, a, r, s', terminated, truncated, n), sampled uniformly.

    Args:
        capacity: the most transitions kept (N); the oldest is overwritten first.
        obs_shape: the shape of one observation.
        obs_dtype: the dtype observations are stored in (``np.uint8`` for Atari frames).
        action_shape: the shape of one action: ``()`` for a discrete action index,
            ``(act_dim,)`` for a continuous action vector.
        action_dtype: the dtype actions are stored in (``np.int64`` indices,
            ``np.float32`` vectors).

    >>> buf = ReplayBuffer.for_spaces(10, gym.spaces.Box(-1, 1, (4,)), gym.spaces.Box(-1, 1, (2,)))
    >>> buf.add(np.zeros(4), np.array([0.5, -0.5]), 1.0, np.zeros(4), False, False)
    0
    >>> batch = buf.sample(8, np.random.default_rng(0))
    >>> batch["action"].shape, batch["action"].dtype
    ((8, 2), dtype('float32'))
    """

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...],
        obs_dtype: type = np.float32,
        *,
        action_shape: tuple[int, ...] = (),
        action_dtype: type = np.int64,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1; got {capacity}")
        self.capacity = capacity
        self.obs = np.zeros((capacity, *obs_shape), dtype=obs_dtype)
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=obs_dtype)
        self.action = np.zeros((capacity, *action_shape), dtype=action_dtype)
        self.r = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.bool_)
        self.truncated = np.zeros(capacity, dtype=np.bool_)
        self.n = np.ones(capacity, dtype=np.int64)
        self.size = 0
        self.pos = 0  # where the next transition goes

    @classmethod
    def for_spaces(
        cls, capacity: int, observation_space: gym.Space, action_space: gym.Space, **kwargs: Any
    ) -> Self:
        """A buffer whose fields fit one env's spaces.

        Observations keep the space's shape and dtype; a ``Discrete`` action is stored as
        an ``int64`` index, a ``Box`` action as a ``float32`` vector of the box's shape.

        Args:
            capacity: the most transitions kept.
            observation_space: the env's (single, not batched) observation space.
            action_space: the env's (single) action space: ``Discrete`` or ``Box``.
            **kwargs: passed on to the constructor (``alpha``, ``eps`` for
                :class:`PrioritizedReplayBuffer`).

        Raises:
            ValueError: for an action space that is neither ``Discrete`` nor ``Box``, or an
                observation space without a fixed shape (``Dict``, ``Tuple``, ...).
        """
        if isinstance(action_space, gym.spaces.Discrete):
            action_shape, action_dtype = (), np.int64
        elif isinstance(action_space, gym.spaces.Box):
            action_shape, action_dtype = action_space.shape, np.float32
        else:
            raise ValueError(
                f"replay buffers store Discrete (int64 index) or Box (float32 vector) actions; got {action_space}"
            )
        if observation_space.shape is None:
            raise ValueError(
                f"the observation space must have a fixed shape (e.g. a Box); got {observation_space}"
            )
        return cls(
            capacity,
            observation_space.shape,
            obs_dtype=observation_space.dtype,
            action_shape=action_shape,
            action_dtype=action_dtype,
            **kwargs,
        )

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        action: int | np.ndarray,
        r: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        n: int = 1,
    ) -> int:
        """Store one transition and return the slot it went into."""
        i = self.pos
        self.obs[i] = obs
        self.action[i] = action
        self.r[i] = r
        self.next_obs[i] = next_obs
        self.terminated[i] = terminated
        self.truncated[i] = truncated
        self.n[i] = n
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return i

    def gather(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        """The transitions in slots ``idx``, one array per field."""
        return dict(
            obs=self.obs[idx],
            action=self.action[idx],
            r=self.r[idx],
            next_obs=self.next_obs[idx],
            terminated=self.terminated[idx],
            truncated=self.truncated[idx],
            n=self.n[idx],
            idx=idx,
        )

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """A batch drawn uniformly with replacement; ``weight`` is 1 for every sample."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        batch = self.gather(rng.integers(self.size, size=batch_size))
        batch["weight"] = np.ones(batch_size, dtype=np.float32)
        return batch


class SumTree:
    """A binary tree whose leaves hold priorities p_i and whose inner nodes hold sums.

    The root holds the total sum_i p_i. Changing one priority updates the log2(N) sums on
    its path to the root, and :meth:`find` walks from the root to the leaf where the
    prefix sum first exceeds u: both O(log N). Drawing u uniformly from [0, total) then
    picks leaf i with probability p_i / sum_k p_k (Schaul et al. 2016, appendix B.2.1).

    Layout: node 1 is the root, node k has children 2k and 2k + 1, and leaf i is node
    ``size + i``, where ``size`` is the capacity rounded up to a power of two (unused
    leaves hold 0, so they are never found). Both methods also take arrays, and then work
    level by level on all of them at once.

    >>> tree = SumTree(4)
    >>> tree.update(np.arange(4), np.array([1.0, 0.0, 2.0, 1.0]))
    >>> tree.total(), tree.find(0.5), tree.find(1.5), tree.find(3.5)
    (4.0, 0, 2, 3)
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1; got {capacity}")
        self.capacity = capacity
        self.size = 1 << (capacity - 1).bit_length()  # leaves: a power of two >= capacity
        self.depth = self.size.bit_length() - 1  # levels below the root
        self.nodes = np.zeros(2 * self.size)  # nodes[0] is unused

    def total(self) -> float:
        """The sum of all priorities."""
        return float(self.nodes[1])

    def get(self, i: int | np.ndarray) -> float | np.ndarray:
        """The priority of leaf (or leaves) ``i``."""
        return self.nodes[self.size + np.asarray(i)]

    def update(self, i: int | np.ndarray, p: float | np.ndarray) -> None:
        """Set the priority of leaf ``i`` to ``p`` (arrays: many leaves at once) and fix the sums."""
        if np.ndim(i) == 0 and np.ndim(p) == 0:  # one leaf (every env step): a plain loop is cheapest
            if not 0 <= i < self.capacity:
                raise IndexError(f"leaf index out of range [0, {self.capacity}): {i}")
            if not (p >= 0 and np.isfinite(p)):
                raise ValueError(f"priorities must be finite and >= 0; got {p}")
            node = self.size + int(i)
            self.nodes[node] = p
            node >>= 1
            while node >= 1:
                self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1]
                node >>= 1
            return
        i, p = np.atleast_1d(np.asarray(i, dtype=np.int64)), np.atleast_1d(np.asarray(p, dtype=np.float64))
        if i.shape != p.shape:
            raise ValueError(f"i and p must have the same shape; got {i.shape} and {p.shape}")
        if np.any((i < 0) | (i >= self.capacity)):
            raise IndexError(f"leaf index out of range [0, {self.capacity}): {i}")
        if np.any(p < 0) or not np.all(np.isfinite(p)):
            raise ValueError(f"priorities must be finite and >= 0; got {p}")
        node = self.size + i
        self.nodes[node] = p  # with repeated leaves, the last write wins
        for _ in range(self.depth):
            node = node >> 1
            # A parent listed twice gets the same sum twice: no need to deduplicate.
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1]

    def find(self, u: float | np.ndarray) -> int | np.ndarray:
        """The leaf i where the prefix sum p_0 + ... + p_i first exceeds ``u`` (0 <= u < total)."""
        scalar = np.ndim(u) == 0
        u = np.atleast_1d(np.asarray(u, dtype=np.float64)).copy()
        node = np.ones(u.shape, dtype=np.int64)
        for _ in range(self.depth):
            left = self.nodes[2 * node]
            go_right = u >= left  # the crucial comparison: u falls past the left subtree's mass
            u -= left * go_right
            node = 2 * node + go_right
        # Rounding can carry u past the last non-empty leaf; clip onto a stored one.
        leaf = np.minimum(node - self.size, self.capacity - 1)
        return int(leaf[0]) if scalar else leaf


class PrioritizedReplayBuffer(ReplayBuffer):
    """Proportional prioritized replay (Schaul et al. 2016): P(i) = p_i^alpha / sum_k p_k^alpha.

    New transitions get the largest priority seen so far, so each is replayed at least
    once soon. A batch is drawn by stratified sampling: the total mass is cut into
    ``batch_size`` equal segments and one u is drawn in each. The importance-sampling
    weights w_i = (N P(i))^-beta / max_j w_j correct the bias that non-uniform sampling
    puts into the expected update; beta is annealed to 1 by the caller.

    Args:
        capacity: the most transitions kept.
        obs_shape: the shape of one observation.
        alpha: priority exponent (0: uniform; Schaul et al. use 0.6).
        eps: added to |delta| so that no transition has probability 0.
        obs_dtype: the dtype observations are stored in.
        action_shape: the shape of one action (as in :class:`ReplayBuffer`).
        action_dtype: the dtype actions are stored in (as in :class:`ReplayBuffer`).
    """

    def __init__(
        self,
        capacity: int,
        obs_shape: tuple[int, ...],
        alpha: float = 0.6,
        eps: float = 1e-6,
        obs_dtype: type = np.float32,
        *,
        action_shape: tuple[int, ...] = (),
        action_dtype: type = np.int64,
    ) -> None:
        super().__init__(capacity, obs_shape, obs_dtype, action_shape=action_shape, action_dtype=action_dtype)
        if alpha < 0:
            raise ValueError(f"alpha must be >= 0; got {alpha}")
        self.alpha, self.eps = alpha, eps
        self.tree = SumTree(capacity)
        self.max_p = 1.0  # the largest priority p (before the exponent alpha) so far

    def add(self, *args, **kwargs) -> int:
        i = super().add(*args, **kwargs)
        self.tree.update(i, self.max_p**self.alpha)
        return i

    def sample(self, batch_size: int, rng: np.random.Generator, beta: float = 1.0) -> dict[str, np.ndarray]:
        """A stratified prioritized batch; ``weight`` holds the importance-sampling weights."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        total = self.tree.total()
        u = (np.arange(batch_size) + rng.random(batch_size)) * (total / batch_size)
        idx = self.tree.find(np.minimum(u, np.nextafter(total, 0)))
        prob = self.tree.get(idx) / total
        w = (self.size * prob) ** -beta
        batch = self.gather(idx)
        batch["weight"] = (w / w.max()).astype(np.float32)
        return batch

    def update_priorities(self, idx: np.ndarray, td_error: np.ndarray) -> None:
        """Set p_i = |delta_i| + eps for the replayed transitions ``idx``."""
        p = np.abs(td_error) + self.eps
        self.max_p = max(self.max_p, float(p.max()))
        self.tree.update(idx, p**self.alpha)
