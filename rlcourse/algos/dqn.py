"""Deep Q-Networks (Mnih et al. 2015) and the extensions Rainbow combines (Hessel et al. 2018).

One module, one training loop; each extension is a switch of :class:`DQNConfig`:

=====================  ==============================================  ===========================
extension              what changes                                    switch
=====================  ==============================================  ===========================
Double DQN             the online net picks a*, the target net          ``double``
                       evaluates it (van Hasselt et al. 2016)
dueling head           Q = V + (A - mean A)  (Wang et al. 2016)          ``dueling``
prioritized replay     sample ~ |delta|^alpha, weights (N P)^-beta      ``prioritized``
                       (Schaul et al. 2016)
n-step returns         bootstrap after n rewards (Sutton 1988;          ``n_step``
                       Rainbow uses n = 3)
noisy nets             learned weight noise replaces epsilon-greedy     ``noisy``
                       (Fortunato et al. 2018)
distributional C51     a categorical return distribution on 51 atoms    ``distributional``
                       (Bellemare et al. 2017)
=====================  ==============================================  ===========================

Read it in the order of the pseudocode: hyperparameters -> targets (pure functions) ->
the agent (network and action selection) -> the loss -> the training loop.

Gymnasium >= 1.0 semantics: ``terminated`` and ``truncated`` are stored separately, and
every target bootstraps unless ``terminated``. A time-limit truncation ends the episode
but not the task, so the value of the state where it happened is still bootstrapped.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from rlcourse.blocks.q_networks import QNetwork, dueling_aggregate, nature_cnn_body
from rlcourse.blocks.replay import PrioritizedReplayBuffer, ReplayBuffer
from rlcourse.blocks.returns import discounted_reward_sum, n_step_return
from rlcourse.blocks.schedules import linear_schedule
from rlcourse.blocks.seeding import seed_everything

__all__ = [
    "Agent",
    "DQNConfig",
    "TrainResult",
    "categorical_projection",
    "discounted_reward_sum",
    "double_dqn_target",
    "dqn_loss",
    "dueling_aggregate",
    "make_env",
    "n_step_return",
    "td_target",
    "train_dqn",
]


# ----------------------------------------------------------------------------------------
# Hyperparameters
# ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DQNConfig:
    """Hyperparameters of DQN and its extensions (the defaults are plain DQN)."""

    total_steps: int = 50_000
    """Environment steps to train for (CartPole: 10^4-10^5; Atari: 10^7-5*10^7)."""
    gamma: float = 0.99
    """Discount factor gamma (0.9-0.999)."""
    lr: float = 1e-3
    """Adam step size alpha (Atari: 6.25e-5-2.5e-4; CartPole: 5e-4-3e-3)."""
    batch_size: int = 64
    """Minibatch size B of each gradient step (32-256)."""
    buffer_size: int = 50_000
    """Replay capacity N in transitions (10^4-10^6)."""
    learning_starts: int = 1_000
    """Environment steps of pure exploration that fill the buffer before learning starts."""
    train_freq: int = 1
    """Environment steps between gradient phases (DQN on Atari: 4)."""
    gradient_steps: int = 1
    """Gradient steps per phase; the replay ratio is gradient_steps / train_freq (0.25-1)."""
    target_update_every: int = 500
    """C: gradient steps between hard copies theta^- <- theta (used when tau = 1; 100-10^4)."""
    tau: float = 1.0
    """Polyak rate tau: theta^- <- tau theta + (1 - tau) theta^- after every gradient step
    (0.001-0.01); tau = 1 means a hard copy every ``target_update_every`` steps instead."""
    eps_start: float = 1.0
    """Exploration rate epsilon at step 0 of the linear schedule."""
    eps_end: float = 0.05
    """Exploration rate epsilon after ``eps_decay_steps`` (0.01-0.1)."""
    eps_decay_steps: int = 10_000
    """Environment steps over which epsilon decays linearly (absolute, not a fraction)."""
    hidden: tuple[int, ...] = (64, 64)
    """Widths of the fully connected hidden layers (Nature CNN: (512,))."""
    network: str = "mlp"
    """``"mlp"`` for vector observations, ``"nature_cnn"`` for 4x84x84 Atari frames."""
    huber: bool = True
    """Huber loss (kappa = 1: quadratic for |delta| <= 1, linear beyond; Mnih et al.'s
    error clipping) instead of the squared error."""
    max_grad_norm: float | None = 10.0
    """Clip the gradient's global L2 norm to this (None: no clipping; 1-10)."""
    double: bool = False
    """Double DQN target: a* from the online net, its value from the target net."""
    dueling: bool = False
    """Dueling head: Q(s, a) = V(s) + A(s, a) - mean_a' A(s, a')."""
    prioritized: bool = False
    """Proportional prioritized replay with a sum tree."""
    per_alpha: float = 0.6
    """Priority exponent alpha: P(i) ~ p_i^alpha (0 = uniform; 0.4-0.7)."""
    per_beta0: float = 0.4
    """Importance-sampling exponent beta at step 0, annealed linearly to 1 at total_steps."""
    per_eps: float = 1e-6
    """Added to |delta| so that every transition keeps a non-zero priority."""
    n_step: int = 1
    """n of the n-step return (1 = one-step Q-learning; Rainbow: 3)."""
    noisy: bool = False
    """Noisy linear layers (factorized Gaussian) for exploration, redrawn for every action and
    update; epsilon is then 0."""
    noisy_sigma0: float = 0.5
    """Initial noise scale sigma_0 of the noisy layers (paper: 0.5)."""
    distributional: bool = False
    """C51: learn a categorical distribution of the return on ``n_atoms`` fixed atoms."""
    n_atoms: int = 51
    """Number of atoms of the C51 support (51 in the paper)."""
    v_min: float = -10.0
    """Lowest atom z_0 of the support (should cover the smallest discounted return)."""
    v_max: float = 10.0
    """Highest atom z_{N-1} (CartPole with gamma = 0.99: returns reach 1 / (1 - gamma) = 100)."""

    def __post_init__(self) -> None:
        checks = {
            "total_steps >= 1": self.total_steps >= 1,
            "0 <= gamma <= 1": 0.0 <= self.gamma <= 1.0,
            "lr > 0": self.lr > 0,
            "batch_size >= 1": self.batch_size >= 1,
            "buffer_size >= batch_size": self.buffer_size >= self.batch_size,
            "learning_starts >= 0": self.learning_starts >= 0,
            "train_freq >= 1 and gradient_steps >= 1": self.train_freq >= 1 and self.gradient_steps >= 1,
            "target_update_every >= 1": self.target_update_every >= 1,
            "0 < tau <= 1": 0.0 < self.tau <= 1.0,
            "0 <= eps_end <= eps_start <= 1": 0.0 <= self.eps_end <= self.eps_start <= 1.0,
            "eps_decay_steps >= 0": self.eps_decay_steps >= 0,
            "network in ('mlp', 'nature_cnn')": self.network in ("mlp", "nature_cnn"),
            "per_alpha >= 0 and 0 <= per_beta0 <= 1": self.per_alpha >= 0 and 0 <= self.per_beta0 <= 1,
            "n_step >= 1": self.n_step >= 1,
            "n_atoms >= 2 and v_min < v_max": self.n_atoms >= 2 and self.v_min < self.v_max,
            "max_grad_norm is None or > 0": self.max_grad_norm is None or self.max_grad_norm > 0,
        }
        failed = [rule for rule, ok in checks.items() if not ok]
        if failed:
            raise ValueError(f"invalid DQNConfig: {', '.join(failed)} does not hold ({self})")

    @property
    def support(self) -> torch.Tensor:
        """The C51 atoms z_i = v_min + i (v_max - v_min) / (N - 1), shape ``(n_atoms,)``."""
        return torch.linspace(self.v_min, self.v_max, self.n_atoms)

    def eps(self, t: int) -> float:
        """Epsilon at environment step ``t`` (0 with noisy nets: their noise explores)."""
        if self.noisy:
            return 0.0
        return linear_schedule(self.eps_start, self.eps_end, self.eps_decay_steps, t)

    def beta(self, t: int) -> float:
        """Prioritized replay's beta at step ``t``: beta_0 -> 1 over training."""
        return linear_schedule(self.per_beta0, 1.0, self.total_steps, t)

    @classmethod
    def cartpole(cls, **overrides: Any) -> DQNConfig:
        """A DQN that solves CartPole-v1 in a few seconds on a laptop CPU.

        The replay ratio of rl-baselines3-zoo's tuned DQN (one gradient step per two env
        steps), done in phases of 32 steps with the target copied after each phase; the
        squared loss, since Huber's capped gradient learns CartPole's Q-scale of about
        1 / (1 - gamma) = 100 slowly.
        """
        settings: dict[str, Any] = dict(
            total_steps=50_000,
            lr=2.3e-3,
            batch_size=64,
            buffer_size=50_000,
            learning_starts=1_000,
            train_freq=64,
            gradient_steps=32,
            target_update_every=32,
            eps_decay_steps=8_000,
            eps_end=0.04,
            hidden=(64, 64),
            huber=False,
            v_min=0.0,
            v_max=100.0,
        )
        settings.update(overrides)
        return cls(**settings)

    @classmethod
    def lunarlander(cls, **overrides: Any) -> DQNConfig:
        """A DQN for LunarLander-v3 (returns of -200..300; 200 counts as solved)."""
        settings: dict[str, Any] = dict(
            total_steps=200_000,
            lr=6.3e-4,
            batch_size=128,
            buffer_size=100_000,
            learning_starts=5_000,
            train_freq=4,
            gradient_steps=2,
            target_update_every=250,
            eps_decay_steps=25_000,
            eps_end=0.05,
            hidden=(256, 256),
            double=True,
            v_min=-300.0,
            v_max=300.0,
        )
        settings.update(overrides)
        return cls(**settings)

    def with_rainbow(self) -> DQNConfig:
        """This config with all six extensions on (Rainbow's ingredients, n = 3)."""
        return replace(
            self, double=True, dueling=True, prioritized=True, n_step=3, noisy=True, distributional=True
        )


# ----------------------------------------------------------------------------------------
# Targets: pure functions of the sampled batch (they work on torch tensors and numpy arrays)
# ----------------------------------------------------------------------------------------


def td_target(r: Any, q_next_max: Any, gamma: Any, terminated: Any) -> Any:
    """The Q-learning target y = r + gamma (1 - terminated) max_a' q_targ(s', a').

    Only ``terminated`` stops bootstrapping. A transition cut by a time limit
    (``truncated``) is not terminal: its s' has a value, and the target uses it.

    Args:
        r: rewards (for n-step transitions, the discounted sum of the n rewards), ``(B,)``.
        q_next_max: max_a' q_targ(s', a'), ``(B,)``.
        gamma: the discount, a float or ``(B,)`` (gamma ** n for n-step transitions).
        terminated: True (or 1.0) where s' is terminal, ``(B,)``.

    >>> td_target(torch.tensor([1.0, 1.0]), torch.tensor([5.0, 5.0]), 0.9, torch.tensor([False, True]))
    tensor([5.5000, 1.0000])
    """
    not_terminal = 1.0 - terminated * 1.0  # "* 1.0" turns bool arrays into floats
    return r + gamma * not_terminal * q_next_max


def double_dqn_target(r: Any, q_next_online: Any, q_next_targ: Any, gamma: Any, terminated: Any) -> Any:
    """The Double DQN target (van Hasselt et al. 2016, eq. 4).

    y = r + gamma (1 - terminated) q_targ(s', argmax_a' q(s', a')): the online network
    *selects* the action and the target network *evaluates* it, so an action whose value
    one network overestimates by chance is not also scored by that same network.

    Args:
        r: rewards, ``(B,)``.
        q_next_online: q(s', .) from the online network, ``(B, A)``.
        q_next_targ: q_targ(s', .) from the target network, ``(B, A)``.
        gamma: the discount, a float or ``(B,)``.
        terminated: True where s' is terminal, ``(B,)``.

    >>> double_dqn_target(torch.tensor([0.0]), torch.tensor([[1.0, 2.0]]), torch.tensor([[9.0, 3.0]]),
    ...                   1.0, torch.tensor([False]))
    tensor([3.])
    """
    if isinstance(q_next_online, np.ndarray):
        a_star = q_next_online.argmax(axis=1)
        q_eval = np.take_along_axis(q_next_targ, a_star[:, None], axis=1)[:, 0]
    else:
        a_star = q_next_online.argmax(dim=1)
        q_eval = q_next_targ.gather(1, a_star[:, None]).squeeze(1)
    return td_target(r, q_eval, gamma, terminated)


def categorical_projection(
    p_next: torch.Tensor, r: torch.Tensor, gamma: Any, terminated: torch.Tensor, z: torch.Tensor
) -> torch.Tensor:
    """Project the distribution of r + gamma z (z ~ p_next) back onto the support z (C51).

    Bellemare et al. 2017, Algorithm 1: each atom z_j moves to Tz_j = r + gamma (1 -
    terminated) z_j, clipped to [v_min, v_max]; its mass p_j is split between the two
    neighbouring atoms l = floor(b_j), u = ceil(b_j) of b_j = (Tz_j - v_min) / dz, in
    proportion to closeness. Mass is preserved, and (inside the support) so is the mean.

    Args:
        p_next: the target distribution at (s', a*), shape ``(B, N)``, rows summing to 1.
        r: rewards, ``(B,)``.
        gamma: the discount, a float or ``(B,)``.
        terminated: True where s' is terminal, ``(B,)``.
        z: the support, increasing and evenly spaced, ``(N,)``.

    Returns:
        The projected distribution m, shape ``(B, N)``.
    """
    B, N = p_next.shape
    if z.shape != (N,):
        raise ValueError(f"p_next has {N} atoms but the support has shape {tuple(z.shape)}")
    v_min, v_max = float(z[0]), float(z[-1])
    dz = (v_max - v_min) / (N - 1)
    gamma = torch.as_tensor(gamma, dtype=p_next.dtype).reshape(-1, 1)
    not_terminal = 1.0 - terminated.to(p_next.dtype).reshape(-1, 1)
    tz = (r.reshape(-1, 1) + gamma * not_terminal * z.reshape(1, -1)).clamp(v_min, v_max)
    b = (tz - v_min) / dz
    l, u = b.floor(), b.ceil()
    # When b lands exactly on an atom, l = u and both weights below are 0: give it all to l.
    w_l = (u - b) + (l == u).to(p_next.dtype)
    w_u = b - l
    m = torch.zeros_like(p_next)
    offset = (torch.arange(B) * N).reshape(-1, 1)
    m.view(-1).index_add_(0, (l.long() + offset).view(-1), (p_next * w_l).view(-1))
    m.view(-1).index_add_(0, (u.long().clamp(max=N - 1) + offset).view(-1), (p_next * w_u).view(-1))
    return m


# ----------------------------------------------------------------------------------------
# The agent: a Q-network and how it picks actions
# ----------------------------------------------------------------------------------------


def make_env(env_id: str, **kwargs: Any) -> gym.Env:
    """``gym.make(env_id)``; Atari ids (``"ALE/..."``) get the DQN paper's preprocessing."""
    if env_id.startswith("ALE/"):
        from rlcourse.envs.atari import make_atari_env  # ale-py is only loaded for Atari

        return make_atari_env(env_id, **kwargs)
    return gym.make(env_id, **kwargs)


def build_q_network(config: DQNConfig, obs_shape: tuple[int, ...], n_actions: int) -> QNetwork:
    """The Q-network the config asks for."""
    if config.network == "nature_cnn":
        if len(obs_shape) != 3:
            raise ValueError(f"the Nature CNN takes (frames, 84, 84) observations; got shape {obs_shape}")
        body, n_features = nature_cnn_body(obs_shape[0]), 64 * 7 * 7
    else:
        if len(obs_shape) != 1:
            raise ValueError(f"the MLP takes flat observations; got shape {obs_shape}")
        body, n_features = nn.Identity(), obs_shape[0]
    return QNetwork(
        body,
        n_features,
        config.hidden,
        n_actions,
        dueling=config.dueling,
        noisy=config.noisy,
        n_atoms=config.n_atoms if config.distributional else 1,
        sigma0=config.noisy_sigma0,
    )


@dataclass
class Agent:
    """A Q-network and the rules that turn its values into actions.

    Attributes:
        q: the online network.
        config: the hyperparameters (they say whether the head is distributional).
        n_actions: |A|.
    """

    q: QNetwork
    config: DQNConfig
    n_actions: int
    z: torch.Tensor = field(init=False)

    def __post_init__(self) -> None:
        self.z = self.config.support

    def q_values(self, obs: torch.Tensor, net: nn.Module | None = None) -> torch.Tensor:
        """Expected Q(s, .) of a batch, ``(B, A)``; for C51 the mean sum_i p_i z_i."""
        out = (net or self.q)(obs)
        if self.config.distributional:
            return (out.softmax(dim=-1) * self.z).sum(dim=-1)
        return out

    @torch.inference_mode()
    def greedy_action(self, obs: np.ndarray) -> int:
        """argmax_a Q(s, a) for one observation (noisy layers use their mean weights)."""
        if self.config.noisy:
            self.q.eval()
            a = int(self.q_values(torch.as_tensor(obs)[None]).argmax())
            self.q.train()
            return a
        return int(self.q_values(torch.as_tensor(obs)[None]).argmax())

    @torch.inference_mode()
    def greedy_actions(self, obs: np.ndarray) -> np.ndarray:
        """argmax_a Q(s, a) for a batch of observations ``(n, ...)`` -> ``(n,)`` (for evaluation)."""
        self.q.eval()  # noisy layers: the mean weights
        a = self.q_values(torch.as_tensor(obs)).argmax(dim=1).numpy()
        self.q.train()
        return a

    @torch.inference_mode()
    def act(self, obs: np.ndarray, eps: float, rng: np.random.Generator) -> int:
        """Epsilon-greedy on the current network; with noisy layers, on a fresh draw of the noise."""
        if rng.random() < eps:
            return int(rng.integers(self.n_actions))
        if self.config.noisy:  # the noise is the exploration: a new draw for every action
            self.q.reset_noise()
        return int(self.q_values(torch.as_tensor(obs)[None]).argmax())


# ----------------------------------------------------------------------------------------
# The loss
# ----------------------------------------------------------------------------------------


def dqn_loss(
    agent: Agent,
    q_targ: nn.Module,
    batch: dict[str, torch.Tensor],
    target_fn: Callable[..., np.ndarray] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The loss of one minibatch, and each sample's TD error (for the priorities).

    Expected-value heads: the (importance-weighted) Huber or squared error between
    q(s, a) and the target. C51: the cross-entropy between the projected target
    distribution and the predicted one; its per-sample value is the "TD error" that
    prioritized replay uses (Hessel et al. 2018).

    Args:
        agent: the learner (its online network gets the gradient).
        q_targ: the frozen target network theta^-.
        batch: tensors ``obs, action, r, next_obs, terminated, truncated, discount, weight``.
        target_fn: an alternative to :func:`td_target` (the exercises' capstone); called on
            numpy arrays ``(r, q_next_max, discount, terminated, truncated)``.

    Returns:
        (loss, td_error): a scalar to minimise, and a ``(B,)`` tensor without gradient.
    """
    config = agent.config
    q, a = agent.q, batch["action"]
    if config.distributional:
        rows = torch.arange(a.shape[0])
        logp = q(batch["obs"])[rows, a].log_softmax(dim=-1)  # log p_i(s, a), (B, N)
        with torch.no_grad():  # semi-gradient: the target is a constant
            p_next = q_targ(batch["next_obs"]).softmax(dim=-1)  # (B, A, N)
            selector = q if config.double else q_targ
            a_star = agent.q_values(batch["next_obs"], selector).argmax(dim=1)
            m = categorical_projection(
                p_next[rows, a_star], batch["r"], batch["discount"], batch["terminated"], agent.z
            )
        per_sample = -(m * logp).sum(dim=-1)
        return (batch["weight"] * per_sample).mean(), per_sample.detach()

    q_sa = q(batch["obs"]).gather(1, a[:, None]).squeeze(1)
    with torch.no_grad():  # semi-gradient: the target is a constant
        q_next_targ = q_targ(batch["next_obs"])
        if config.double:
            y = double_dqn_target(
                batch["r"], q(batch["next_obs"]), q_next_targ, batch["discount"], batch["terminated"]
            )
        elif target_fn is not None:
            args = (batch["r"], q_next_targ.max(dim=1).values, batch["discount"])
            y = target_fn(*(x.numpy() for x in args), batch["terminated"].numpy(), batch["truncated"].numpy())
            y = torch.as_tensor(np.asarray(y), dtype=torch.float32)
        else:
            y = td_target(batch["r"], q_next_targ.max(dim=1).values, batch["discount"], batch["terminated"])
    err = nn.functional.huber_loss if config.huber else nn.functional.mse_loss
    loss = (batch["weight"] * err(q_sa, y, reduction="none")).mean()
    return loss, (y - q_sa).detach()


# ----------------------------------------------------------------------------------------
# The training loop
# ----------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    """What a training run produced.

    Attributes:
        episode_returns: the undiscounted return of each finished training episode.
        episode_lengths: the length of each finished episode.
        episode_ends: the number of env steps done when each episode ended.
        agent: the trained agent (``agent.greedy_action(obs)`` is the learned policy).
        env_steps: env steps taken (fewer than ``total_steps`` if the callback stopped it).
        updates: gradient steps taken.
        wall_s: wall-clock seconds of the run, callback time included.
        callback_s: wall-clock seconds spent in the callback.
    """

    episode_returns: np.ndarray
    episode_lengths: np.ndarray
    episode_ends: np.ndarray
    agent: Agent
    env_steps: int
    updates: int
    wall_s: float
    callback_s: float


class NStepWindow:
    """Turns a stream of one-step transitions into n-step ones (``n = 1``: passes them on).

    A transition leaves when its window holds n steps, or when the episode ends; at an
    end every transition still waiting leaves with the shorter window up to that end.
    """

    def __init__(self, n: int, gamma: float) -> None:
        self.n, self.gamma = n, gamma
        self.window: deque[tuple[Any, ...]] = deque()

    def push(
        self, obs: np.ndarray, a: int, r: float, next_obs: np.ndarray, terminated: bool, truncated: bool
    ) -> list[tuple[Any, ...]]:
        """Add a step; return the n-step transitions (s, a, g, s', terminated, truncated, m) now complete."""
        self.window.append((obs, a, r, next_obs, terminated, truncated))
        out = []
        while self.window and (len(self.window) == self.n or terminated or truncated):
            steps = list(self.window)
            g, m = discounted_reward_sum([s[2] for s in steps], [s[4] or s[5] for s in steps], self.gamma)
            last = steps[m - 1]
            out.append((steps[0][0], steps[0][1], g, last[3], last[4], last[5], m))
            self.window.popleft()
        return out


def train_dqn(
    env_id: str,
    config: DQNConfig,
    seed: int,
    callback: Callable[[int, Agent], bool] | None = None,
    callback_every: int = 1000,
    *,
    target_fn: Callable[..., np.ndarray] | None = None,
) -> TrainResult:
    """Train a DQN (with the extensions ``config`` switches on) on a Gymnasium env.

    Args:
        env_id: a registered Gymnasium id, e.g. ``"CartPole-v1"`` (``"ALE/..."`` for Atari).
        config: the hyperparameters.
        seed: seeds the env, the network initialisation, exploration and replay.
        callback: called as ``callback(env_steps, agent)`` every ``callback_every`` env
            steps; training stops when it returns True.
        callback_every: env steps between callback calls.
        target_fn: replaces :func:`td_target` (plain DQN only); see :func:`dqn_loss`.

    Returns:
        A :class:`TrainResult`.
    """
    if callback_every < 1:
        raise ValueError(f"callback_every must be >= 1; got {callback_every}")
    if target_fn is not None and (config.double or config.distributional):
        raise ValueError("target_fn replaces the one-step target of plain (non-double, non-C51) DQN")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # small networks: thread start-up costs more than it saves
    try:
        return _train(env_id, config, seed, callback, callback_every, target_fn)
    finally:
        torch.set_num_threads(threads)


def _train(
    env_id: str,
    config: DQNConfig,
    seed: int,
    callback: Callable[[int, Agent], bool] | None,
    callback_every: int,
    target_fn: Callable[..., np.ndarray] | None,
) -> TrainResult:
    start = time.perf_counter()
    rng = seed_everything(seed)
    env = make_env(env_id)
    if not isinstance(env.action_space, gym.spaces.Discrete):
        raise ValueError(f"DQN needs a discrete action space; {env_id} has {env.action_space}")
    obs_space = env.observation_space
    n_actions = int(env.action_space.n)
    agent = Agent(build_q_network(config, obs_space.shape, n_actions), config, n_actions)
    q_targ = build_q_network(config, obs_space.shape, n_actions)
    q_targ.load_state_dict(agent.q.state_dict())
    q_targ.requires_grad_(False)
    opt = torch.optim.Adam(agent.q.parameters(), lr=config.lr, fused=True)  # fused: faster on CPU
    online_params, targ_params = list(agent.q.parameters()), list(q_targ.parameters())
    if config.prioritized:
        buffer = PrioritizedReplayBuffer(
            config.buffer_size, obs_space.shape, config.per_alpha, config.per_eps, obs_space.dtype
        )
    else:
        buffer = ReplayBuffer(config.buffer_size, obs_space.shape, obs_space.dtype)
    window = NStepWindow(config.n_step, config.gamma)

    returns, lengths, ends = [], [], []
    ep_return, ep_len, updates, callback_s = 0.0, 0, 0, 0.0
    obs, _ = env.reset(seed=seed)
    t = 0
    for t in range(1, config.total_steps + 1):
        a = agent.act(obs, config.eps(t - 1), rng)
        next_obs, r, terminated, truncated, _ = env.step(a)
        for transition in window.push(obs, a, float(r), next_obs, terminated, truncated):
            buffer.add(*transition)
        ep_return, ep_len = ep_return + float(r), ep_len + 1
        obs = next_obs
        if terminated or truncated:
            returns.append(ep_return)
            lengths.append(ep_len)
            ends.append(t)
            ep_return, ep_len = 0.0, 0
            obs, _ = env.reset()

        if t >= config.learning_starts and t % config.train_freq == 0:
            for _ in range(config.gradient_steps):
                _gradient_step(agent, q_targ, opt, buffer, config, t, rng, target_fn)
                updates += 1
                if config.tau < 1.0:  # Polyak averaging: theta^- <- tau theta + (1 - tau) theta^-
                    with torch.no_grad():
                        torch._foreach_lerp_(targ_params, online_params, config.tau)
                elif updates % config.target_update_every == 0:  # hard copy every C steps
                    q_targ.load_state_dict(agent.q.state_dict())

        if callback is not None and t % callback_every == 0:
            c0 = time.perf_counter()
            stop = callback(t, agent)
            callback_s += time.perf_counter() - c0
            if stop:
                break
    env.close()
    return TrainResult(
        episode_returns=np.array(returns),
        episode_lengths=np.array(lengths, dtype=np.int64),
        episode_ends=np.array(ends, dtype=np.int64),
        agent=agent,
        env_steps=t,
        updates=updates,
        wall_s=time.perf_counter() - start,
        callback_s=callback_s,
    )


def _gradient_step(
    agent: Agent,
    q_targ: nn.Module,
    opt: torch.optim.Optimizer,
    buffer: ReplayBuffer,
    config: DQNConfig,
    t: int,
    rng: np.random.Generator,
    target_fn: Callable[..., np.ndarray] | None,
) -> None:
    if config.prioritized:
        sample = buffer.sample(config.batch_size, rng, beta=config.beta(t))
    else:
        sample = buffer.sample(config.batch_size, rng)
    batch = {k: torch.from_numpy(v) for k, v in sample.items() if k != "idx"}  # no copies
    batch["discount"] = config.gamma ** batch.pop("n").to(torch.float32)  # gamma^m, m = steps spanned
    if config.noisy:  # fresh noise for every update, in both networks
        agent.q.reset_noise()
        q_targ.reset_noise()
    loss, td_error = dqn_loss(agent, q_targ, batch, target_fn)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if config.max_grad_norm is not None:
        nn.utils.clip_grad_norm_(opt.param_groups[0]["params"], config.max_grad_norm, foreach=True)
    opt.step()
    if config.prioritized:
        buffer.update_priorities(sample["idx"], td_error.numpy())
