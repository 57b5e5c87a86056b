"""Rollouts: T steps from each of N parallel environments, in one time-major batch.

A2C (lecture 05), PPO (lecture 06) and IMPALA's actors (lecture 08) all learn from the
same data: T steps of N envs of a Gymnasium vector env, stored as ``(T, N, ...)``
arrays. This module is the one place that knows how a vector env resets its episodes,
so that no algorithm has to.

**Autoreset.** A Gymnasium >= 1.0 vector env starts a new episode in a sub-env by itself
when the old one ends, in one of two ways (``envs.metadata["autoreset_mode"]``):

- ``SAME_STEP``: the step that ends an episode returns the *reset* observation; the
  episode's final observation is in ``info["final_obs"]``.
- ``NEXT_STEP`` (Gymnasium's default): the step that ends an episode returns the final
  observation; the *next* call resets that sub-env, ignores its action and returns the
  reset observation with reward 0. That call is a reset step, not a transition.

:class:`RolloutCollector` reads both, and gives the same transitions either way.

**Reset steps never enter a loss.** All N envs step together, so a ``NEXT_STEP`` reset
step still fills a row of the ``(T, N)`` grid. It stays there, marked
``mask = False``, because the return recursions run along the grid's time axis; it
cannot leak into any real step's target, because the row before it ends an episode and
every recursion stops there. The loss then takes :meth:`Rollout.flatten` of each field:
only the real transitions, with no mask left to apply. Under ``SAME_STEP``, the default of
:func:`make_vector_env`, every row is a real transition and ``mask`` is all True.

**The convention the returns block reads** (:mod:`rlcourse.blocks.returns`): step t
carries ``rew[t]`` = R_{t+1}, ``terminated[t]``, ``truncated[t]`` and
``v_next[t]`` = v(S_{t+1}), the value of the state the step led to. Targets bootstrap
from ``v_next`` unless ``terminated``. At a truncation ``v_next`` is the value of the
episode's *final* observation, not of the reset observation that replaced it; where
``terminated`` it is 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import RecordEpisodeStatistics

PolicyFn = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor | None]]
ValueFn = Callable[[torch.Tensor], torch.Tensor]


@dataclass(frozen=True, eq=False)  # eq: tensors have no single truth value
class Rollout:
    """T steps of N envs, time-major: every per-step field has shape ``(T, N, ...)``.

    Row t of column i is the step env i took at the rollout's t-th call of
    ``envs.step``. Tensors hold data, not graphs: the loss recomputes ``logp`` and ``v``
    from ``obs`` with gradients.

    Attributes:
        obs: S_t, the observation each action was chosen in, ``(T, N, *obs_shape)``.
        act: A_t, the action sent to the env, ``(T, N, *act_shape)``.
        logp: log pi(A_t | S_t) under the policy that acted (the behaviour policy mu
            for IMPALA), ``(T, N)``; None if the policy gave none.
        rew: R_{t+1}, ``(T, N)``, float32.
        terminated: S_{t+1} is terminal (its value is 0), ``(T, N)``, bool.
        truncated: a time limit cut the episode at S_{t+1} (its value is not 0),
            ``(T, N)``, bool. Both flags may be True: then it terminated.
        v: v(S_t), ``(T, N)``; None without a value function.
        v_next: v(S_{t+1}): the value of the final observation at a truncation, 0 where
            ``terminated``, ``(T, N)``; None without a value function.
        mask: True where the row is a real transition; False only on ``NEXT_STEP``
            reset steps, whose fields carry no transition. ``(T, N)``, bool.
        last_obs: the observation the next rollout starts from, ``(N, *obs_shape)``.
        ep_ret: the undiscounted returns of the episodes that ended during the
            rollout, in the order they ended (float64).
        ep_len: their lengths in steps (int64).
    """

    obs: torch.Tensor
    act: torch.Tensor
    logp: torch.Tensor | None
    rew: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    v: torch.Tensor | None
    v_next: torch.Tensor | None
    mask: torch.Tensor
    last_obs: np.ndarray
    ep_ret: np.ndarray
    ep_len: np.ndarray

    @property
    def n_transitions(self) -> int:
        """How many rows are real transitions (T * N under ``SAME_STEP``)."""
        return int(self.mask.sum())

    def flatten(self, x: torch.Tensor) -> torch.Tensor:
        """The real transitions of a ``(T, N, ...)`` field, as one ``(M, ...)`` batch.

        Use it on every field and on the targets computed from them (advantages,
        returns), so that the loss sees each real transition once and no reset step.
        Rows come out in time-major order (all envs at t = 0, then t = 1, ...).
        """
        if tuple(x.shape[:2]) != tuple(self.mask.shape):
            raise ValueError(
                f"x must have shape (T, N, ...) = {tuple(self.mask.shape)}; got {tuple(x.shape)}"
            )
        return x[self.mask]


class RolloutCollector:
    """Collects successive rollouts from one vector env, carrying its state between them.

    The collector keeps the current observations and, for ``NEXT_STEP`` envs, which
    sub-envs owe a reset step, so that an episode may run across the boundary of two
    rollouts. One policy call and one value call are made per step, batched over the N
    envs; under ``SAME_STEP`` one more value call per step, on the final observations
    of the episodes truncated at that step, if any were.

    Args:
        envs: a Gymnasium vector env (``SAME_STEP`` or ``NEXT_STEP`` autoreset) wrapped
            in ``gymnasium.wrappers.vector.RecordEpisodeStatistics``, as
            :func:`make_vector_env` builds it.
        policy_fn: a batch of observations ``(N, *obs_shape)`` -> (actions ``(N, ...)``,
            log-probabilities ``(N,)`` or None).
        value_fn: observations ``(B, *obs_shape)`` -> values ``(B,)``; None to skip
            values (an IMPALA actor: the learner computes them).
        device: where observations are sent for the two functions, and where the
            rollout's tensors live.
        seed: seeds the first reset; None continues the env's generators (those
            :func:`make_vector_env` has seeded).

    >>> envs = make_vector_env("CartPole-v1", n_envs=2, seed=0)
    >>> push_left = lambda obs: (torch.zeros(len(obs), dtype=torch.long), None)
    >>> collector = RolloutCollector(envs, push_left, value_fn=lambda obs: obs[:, 0])
    >>> ro = collector.collect(T=5)
    >>> ro.obs.shape, ro.rew.shape, ro.n_transitions, ro.logp
    (torch.Size([5, 2, 4]), torch.Size([5, 2]), 10, None)
    """

    def __init__(
        self,
        envs: gym.vector.VectorEnv,
        policy_fn: PolicyFn,
        value_fn: ValueFn | None = None,
        device: torch.device | str = "cpu",
        seed: int | None = None,
    ) -> None:
        # RecordEpisodeStatistics makes the same assumption when the tag is missing.
        self.mode = AutoresetMode(envs.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        if self.mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
            raise ValueError(f"the vector env must autoreset (SAME_STEP or NEXT_STEP); got {self.mode}")
        if not _has_episode_statistics(envs):
            raise ValueError("wrap the vector env in gymnasium.wrappers.vector.RecordEpisodeStatistics")
        self.envs, self.policy_fn, self.value_fn = envs, policy_fn, value_fn
        self.n_envs, self.device = envs.num_envs, torch.device(device)
        self.obs, _ = envs.reset(seed=seed)
        self.pending_reset = np.zeros(self.n_envs, dtype=bool)  # NEXT_STEP: this step only resets

    def collect(self, T: int) -> Rollout:
        """Step every env T times and return the rollout; the next call carries on from it."""
        if T < 1:
            raise ValueError(f"T must be >= 1; got {T}")
        return self._collect(T, max_T=T)

    def collect_until_done(self, max_T: int = 100_000) -> Rollout:
        """Step every env until each has ended at least one episode, and return the rollout.

        The rollout's T is the step on which the last env's first episode end came; envs
        that ended earlier kept stepping (into their next episode) meanwhile. This is
        how REINFORCE (lecture 04) collects N complete episodes: made right after a
        reset, every env starts a fresh episode at t = 0. The next call carries on.

        Args:
            max_T: the most steps to take; raises ``RuntimeError`` if some env has not
                ended an episode by then.

        >>> envs = make_vector_env("CartPole-v1", n_envs=3, seed=0)
        >>> push_left = lambda obs: (torch.zeros(len(obs), dtype=torch.long), None)
        >>> ro = RolloutCollector(envs, push_left).collect_until_done()
        >>> done = ro.terminated | ro.truncated  # every env ended; the last one at the last step
        >>> bool(done.any(0).all()), bool(done[-1].any()), bool(done[:-1].any(0).all())
        (True, True, False)
        """
        if max_T < 1:
            raise ValueError(f"max_T must be >= 1; got {max_T}")
        return self._collect(None, max_T)

    def _collect(self, T: int | None, max_T: int) -> Rollout:
        # T steps, or (T None) until every env has ended an episode, in at most max_T steps.
        N = self.n_envs
        steps: dict[str, list] = {k: [] for k in ("obs", "act", "logp", "rew", "term", "trunc", "v", "mask")}
        finals = []  # (t, envs truncated at t, v of their final obs): SAME_STEP only
        ep_ret, ep_len = [], []
        ended = np.zeros(N, dtype=bool)  # each env has ended an episode in this rollout
        t = 0
        with torch.no_grad():  # a rollout is data; the loss recomputes what needs gradients
            while (t < T) if T is not None else not ended.all():
                if t == max_T:
                    raise RuntimeError(f"{int((~ended).sum())} of {N} envs ended no episode in {max_T} steps")
                obs = self._tensor(self.obs)
                act, logp = self.policy_fn(obs)
                act = torch.as_tensor(act, device=self.device)
                steps["obs"].append(obs)
                steps["act"].append(act)
                steps["logp"].append(None if logp is None else self._check(logp, "logp", N))
                steps["v"].append(None if self.value_fn is None else self._check(self.value_fn(obs), "v", N))
                steps["mask"].append(
                    ~self.pending_reset if self.mode is AutoresetMode.NEXT_STEP else np.ones(N, bool)
                )

                self.obs, rew, term, trunc, info = self.envs.step(act.cpu().numpy())
                steps["rew"].append(rew)
                steps["term"].append(term)
                steps["trunc"].append(trunc)
                if self.mode is AutoresetMode.NEXT_STEP:
                    # The final observation is self.obs: the next row's v(S_t) is v_next here.
                    self.pending_reset = term | trunc
                else:
                    # self.obs is already the reset observation: the value of a truncated
                    # episode's final observation comes from info, in one batched call.
                    cut = np.flatnonzero(trunc & ~term)
                    if cut.size and self.value_fn is not None:
                        final_obs = self._tensor(np.stack(info["final_obs"][cut]))
                        finals.append((t, cut, self._check(self.value_fn(final_obs), "v", cut.size)))
                if "_episode" in info:  # RecordEpisodeStatistics: the episodes that ended here
                    ended_now = info["_episode"]
                    ep_ret.extend(info["episode"]["r"][ended_now].tolist())
                    ep_len.extend(info["episode"]["l"][ended_now].tolist())
                ended |= term | trunc
                t += 1

            term = torch.as_tensor(np.stack(steps["term"]), device=self.device)
            trunc = torch.as_tensor(np.stack(steps["trunc"]), device=self.device)
            v = v_next = None
            if self.value_fn is not None:
                v = torch.stack(steps["v"])
                v_last = self._check(self.value_fn(self._tensor(self.obs)), "v", N)
                v_next = torch.cat([v[1:], v_last[None]])  # v(S_{t+1}) = the next row's v(S_t)...
                if self.mode is AutoresetMode.SAME_STEP:
                    v_final = torch.zeros_like(v_next)  # v(final obs) where truncated
                    for t_cut, cut, v_cut in finals:
                        v_final[t_cut, torch.as_tensor(cut)] = v_cut
                    v_next = torch.where(trunc, v_final, v_next)  # ...but not across a reset
                v_next = torch.where(term, torch.zeros_like(v_next), v_next)  # a terminal state is worth 0

        return Rollout(
            obs=torch.stack(steps["obs"]),
            act=torch.stack(steps["act"]),
            logp=None if steps["logp"][0] is None else torch.stack(steps["logp"]),
            rew=torch.as_tensor(np.stack(steps["rew"]), dtype=torch.float32, device=self.device),
            terminated=term,
            truncated=trunc,
            v=v,
            v_next=v_next,
            mask=torch.as_tensor(np.stack(steps["mask"]), device=self.device),
            last_obs=np.copy(self.obs),
            ep_ret=np.asarray(ep_ret, dtype=np.float64),
            ep_len=np.asarray(ep_len, dtype=np.int64),
        )

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        # A copy: a vector env may write its next observations into the same buffer.
        x = torch.tensor(np.asarray(x), device=self.device)
        return x.float() if x.is_floating_point() else x  # float64 observations -> float32

    def _check(self, x: torch.Tensor, name: str, n: int) -> torch.Tensor:
        x = torch.as_tensor(x, device=self.device)
        # A (n, 1) value head would broadcast silently against (n,) rewards: reject it here.
        if tuple(x.shape) != (n,):
            raise ValueError(f"{name} must have shape ({n},), one entry per env; got {tuple(x.shape)}")
        return x.float()


def make_vector_env(
    env_id: str,
    n_envs: int,
    seed: int,
    autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP,
    **env_kwargs: Any,
) -> gym.vector.VectorEnv:
    """N copies of an env in one vector env, recording episode statistics, seeded.

    The env's native vector implementation (CartPole's, say) is used when it has one
    that resets in the requested mode; otherwise a ``SyncVectorEnv``. ``SAME_STEP`` is
    the default here (not Gymnasium's ``NEXT_STEP``) because then every env step is a
    transition: no step is spent on resets, and a rollout holds exactly T * N of them.

    Args:
        env_id: a registered Gymnasium id.
        n_envs: the number of envs N, >= 1.
        seed: seeds the first reset (env i gets seed + i) and the action space.
        autoreset_mode: ``AutoresetMode.SAME_STEP`` or ``AutoresetMode.NEXT_STEP``.
        **env_kwargs: passed to the env's constructor (``max_episode_steps``, ...).

    Returns:
        The vector env wrapped in ``gymnasium.wrappers.vector.RecordEpisodeStatistics``
        and reset once with ``seed``; a :class:`RolloutCollector` made without a seed
        carries on from there.
    """
    if n_envs < 1:
        raise ValueError(f"n_envs must be >= 1; got {n_envs}")
    mode = AutoresetMode(autoreset_mode)
    if mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
        raise ValueError(f"autoreset_mode must be SAME_STEP or NEXT_STEP; got {mode}")
    envs = None
    if gym.spec(env_id).vector_entry_point is not None:
        envs = gym.make_vec(env_id, n_envs, vectorization_mode="vector_entry_point", **env_kwargs)
        if envs.metadata.get("autoreset_mode") != mode:  # native vector envs support one mode
            envs.close()
            envs = None
    if envs is None:
        envs = gym.make_vec(
            env_id, n_envs, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **env_kwargs
        )
    envs = RecordEpisodeStatistics(envs)
    envs.reset(seed=seed)
    envs.action_space.seed(seed)
    return envs


def _has_episode_statistics(envs: gym.vector.VectorEnv) -> bool:
    while isinstance(envs, gym.vector.VectorWrapper):
        if isinstance(envs, RecordEpisodeStatistics):
            return True
        envs = envs.env
    return False


class TrainingLog:
    """What an on-policy training loop records after each rollout, and its callback.

    It counts env steps, keeps the undiscounted return of every episode that finished (from
    the rollout's episode statistics) with the env step it finished at (to the resolution
    of one rollout), and calls ``callback(env_steps, model)`` each time the count crosses
    a multiple of ``callback_every``.

    Args:
        callback: called as ``callback(env_steps, model)``; True stops training (or None).
        callback_every: env steps between callbacks, >= 1.
    """

    def __init__(
        self, callback: Callable[[int, Any], bool] | None = None, callback_every: int = 10_000
    ) -> None:
        if callback_every < 1:
            raise ValueError(f"callback_every must be >= 1; got {callback_every}")
        self.callback, self.callback_every = callback, callback_every
        self.steps, self.returns, self.ends = 0, [], []
        self._next_callback = callback_every

    def record(self, roll: Rollout, model: Any) -> bool:
        """Add one rollout; return True when the callback asks to stop training."""
        self.steps += roll.n_transitions
        self.returns += roll.ep_ret.tolist()
        self.ends += [self.steps] * len(roll.ep_ret)
        if self.callback is None or self.steps < self._next_callback:
            return False
        self._next_callback += self.callback_every
        return bool(self.callback(self.steps, model))
