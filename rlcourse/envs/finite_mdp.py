"""A finite MDP and the exact solution of any policy on it: one linear solve each.

With finitely many states and actions, everything the course computes about a fixed
policy pi is linear algebra (Sutton & Barto 2018, sections 3.5, 4.1 and 9.2): the state
values v_pi, the action values q_pi, the advantage, the expected number of visits eta
and the state distribution. Lectures use these exact numbers to check what their
sampled algorithms estimate.

Conventions, one layout for the whole course:

- ``P[s, a, s']`` = Pr(S' = s' | S = s, A = a), shape ``(S, A, S)``. A row may sum to
  less than 1: the rest, ``1 - P[s, a].sum()``, is the probability that the episode
  ends (Gymnasium's ``terminated``) after taking a in s. The terminal state is left
  implicit: its value is 0, so it never needs a row of its own.
- ``R[s, a]`` = r(s, a), the expected reward of taking a in s, shape ``(S, A)``.
- A policy is an array ``pi[s, a]`` = pi(a | s), shape ``(S, A)``, each row a
  distribution. The exact solutions accept a torch tensor too, and are then computed
  in torch, so that autograd differentiates *through* the linear solves (lecture 04
  gets the exact policy gradient this way). torch is never imported here: lectures
  that use numpy only do not pay for it.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

# A policy is a numpy array or a torch tensor; "Any" keeps torch out of the imports.
Policy = Any


def _torch_of(pi: Policy) -> Any:
    """The torch module if ``pi`` is a torch tensor, else None (torch cannot be needed unless imported)."""
    torch = sys.modules.get("torch")
    return torch if torch is not None and isinstance(pi, torch.Tensor) else None


@dataclass(frozen=True)
class Episodes:
    """A batch of sampled episodes, flattened in time order, one episode after another.

    Attributes:
        ep: the episode each step belongs to, shape ``(N,)`` (0, 0, 0, 1, 1, 2, ...).
        s: states S_t, shape ``(N,)``.
        a: actions A_t, shape ``(N,)``.
        r: rewards R_{t+1}, shape ``(N,)``.
        done: True at the last step of each episode, shape ``(N,)``.
        terminated: True where the episode really ended (False where ``max_steps`` cut it:
            Gymnasium's ``truncated``, after which a learner must still bootstrap).
        n_episodes: the number of episodes.
    """

    ep: np.ndarray
    s: np.ndarray
    a: np.ndarray
    r: np.ndarray
    done: np.ndarray
    terminated: np.ndarray
    n_episodes: int


@dataclass(frozen=True)
class FiniteMDP:
    """A finite MDP: transitions, expected rewards, a discount and a start distribution.

    Attributes:
        P: transition probabilities P[s, a, s'], shape ``(S, A, S)``; each row ``P[s, a]``
            sums to at most 1, the rest being the probability of termination (value 0).
        R: expected rewards r(s, a), shape ``(S, A)``.
        gamma: discount factor gamma in [0, 1]; with gamma = 1 a policy must terminate
            for its values to be finite (the linear solves are singular otherwise).
        mu0: start-state distribution d_0(s), shape ``(S,)``; needed only for what depends
            on where episodes start (visits, state distribution, sampling episodes).

    >>> P = np.zeros((2, 1, 2)); P[0, 0, 1] = 1.0  # 0 -> 1 -> end
    >>> mdp = FiniteMDP(P, R=np.array([[1.0], [2.0]]), gamma=0.5, mu0=np.array([1.0, 0.0]))
    >>> pi = np.ones((2, 1))
    >>> mdp.v_pi(pi), mdp.discounted_visits(pi)
    (array([2., 2.]), array([1. , 0.5]))
    """

    P: np.ndarray
    R: np.ndarray
    gamma: float
    mu0: np.ndarray | None = None

    def __post_init__(self) -> None:
        # Accept lists; float64 throughout (asarray returns float64 arrays themselves).
        object.__setattr__(self, "P", np.asarray(self.P, dtype=np.float64))
        object.__setattr__(self, "R", np.asarray(self.R, dtype=np.float64))
        if self.R.ndim != 2:
            raise ValueError(f"R must have shape (S, A); got {self.R.shape}")
        S, A = self.R.shape
        if self.P.shape != (S, A, S):
            raise ValueError(f"P must have shape (S, A, S) = ({S}, {A}, {S}); got {self.P.shape}")
        if np.any(self.P < 0) or np.any(self.P.sum(axis=-1) > 1 + 1e-12):
            raise ValueError(
                "each row P[s, a, :] must be non-negative and sum to at most 1 (the rest is termination)"
            )
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1]; got {self.gamma}")
        if self.mu0 is not None:
            object.__setattr__(self, "mu0", np.asarray(self.mu0, dtype=np.float64))
            if self.mu0.shape != (S,) or np.any(self.mu0 < 0) or not np.isclose(self.mu0.sum(), 1.0):
                raise ValueError(f"mu0 must be a distribution over the {S} states; got {self.mu0}")

    @property
    def n_states(self) -> int:
        """Number of (non-terminal) states S."""
        return self.R.shape[0]

    @property
    def n_actions(self) -> int:
        """Number of actions A."""
        return self.R.shape[1]

    # ---------------------------------------------------------------- exact solutions

    def _check_policy(self, pi: Policy) -> Policy:
        torch = _torch_of(pi)
        pi_np = pi.detach().cpu().numpy() if torch else np.asarray(pi, dtype=np.float64)
        if pi_np.shape != (self.n_states, self.n_actions):
            raise ValueError(f"pi must have shape ({self.n_states}, {self.n_actions}); got {pi_np.shape}")
        if np.any(pi_np < 0) or not np.allclose(pi_np.sum(axis=1), 1.0):
            raise ValueError("each row pi[s, :] must be a distribution over actions")
        return pi if torch else pi_np

    def _model(self, pi: Policy) -> tuple[Any, Any, Any, Any]:
        """(lib, pi, P, R): numpy and float64 arrays, or torch and tensors of pi's dtype."""
        pi = self._check_policy(pi)
        torch = _torch_of(pi)
        if torch:
            return torch, pi, torch.as_tensor(self.P, dtype=pi.dtype), torch.as_tensor(self.R, dtype=pi.dtype)
        return np, pi, self.P, self.R

    def P_pi(self, pi: Policy) -> Policy:
        """P_pi[s, s'] = sum_a pi(a | s) P[s, a, s'], the state-to-state transitions under pi.

        Shape ``(S, S)``; a row sums to less than 1 where pi may terminate.
        """
        lib, pi, P, _ = self._model(pi)
        return lib.einsum("sa,sat->st", pi, P)

    def r_pi(self, pi: Policy) -> Policy:
        """r_pi[s] = sum_a pi(a | s) R[s, a], the expected reward of one step under pi; shape ``(S,)``."""
        _, pi, _, R = self._model(pi)
        return (pi * R).sum(-1)

    def v_pi(self, pi: Policy) -> Policy:
        """The state values of pi, from the Bellman equation v = r_pi + gamma P_pi v (S&B eq. 4.4).

        One linear solve, (I - gamma P_pi) v = r_pi; shape ``(S,)``. For a tensor ``pi``
        the solve is torch's, and gradients flow through it.
        """
        lib, pi, P, _ = self._model(pi)
        eye = lib.eye(self.n_states, dtype=P.dtype)
        return lib.linalg.solve(eye - self.gamma * self.P_pi(pi), self.r_pi(pi))

    def q_pi(self, pi: Policy) -> Policy:
        """The action values q_pi(s, a) = R[s, a] + gamma sum_s' P[s, a, s'] v_pi(s'); shape ``(S, A)``.

        Termination adds nothing: the mass missing from a row leads to value 0.
        """
        _, pi, P, R = self._model(pi)
        return R + self.gamma * P @ self.v_pi(pi)

    def advantage(self, pi: Policy) -> Policy:
        """The advantage q_pi(s, a) - v_pi(s); shape ``(S, A)``. Its mean under pi(. | s) is 0."""
        return self.q_pi(pi) - self.v_pi(pi)[:, None]

    def discounted_visits(self, pi: Policy) -> Policy:
        """eta(s) = sum_k gamma^k Pr(S_k = s), S_0 ~ mu0: the expected discounted number of visits.

        It solves eta = mu0 + gamma P_pi^T eta (S&B eq. 9.2 and the box on page 199, there
        with gamma = 1). With gamma = 1, sum_s eta(s) is the expected episode length. For
        every gamma, sum_s eta(s) r_pi(s) = sum_s mu0(s) v_pi(s). Shape ``(S,)``; needs mu0.
        """
        if self.mu0 is None:
            raise ValueError("discounted_visits needs a start distribution: build the FiniteMDP with mu0")
        lib, pi, P, _ = self._model(pi)
        mu0 = self.mu0 if lib is np else lib.as_tensor(self.mu0, dtype=P.dtype)
        eye = lib.eye(self.n_states, dtype=P.dtype)
        return lib.linalg.solve(eye - self.gamma * self.P_pi(pi).T, mu0)

    def state_distribution(self, pi: Policy) -> Policy:
        """eta / sum(eta): where pi spends its (discounted) time when it starts from mu0; shape ``(S,)``.

        With gamma = 1 in an episodic task this is the on-policy distribution d_pi(s)
        (S&B eq. 9.3, where it is called mu), the weighting of the episodic
        policy-gradient theorem. With gamma < 1 it is the normalised discounted
        visitation, (1 - gamma) eta when pi never terminates. Either way it depends on
        mu0; for the long-run distribution of a continuing task, which does not, use
        :meth:`stationary_distribution`.
        """
        eta = self.discounted_visits(pi)
        return eta / eta.sum()

    def stationary_distribution(self, pi: np.ndarray) -> np.ndarray:
        """The stationary distribution d of P_pi, d P_pi = d, of a continuing task; shape ``(S,)``.

        The long-run fraction of time pi spends in each state, whatever the start: the
        on-policy distribution d_pi of a continuing task (S&B sections 9.2 and 10.3); numpy only.

        Raises:
            ValueError: if pi can terminate (a row of P_pi sums to less than 1), or if
                the distribution is not unique (P_pi has more than one recurrent class).
        """
        P_pi = self.P_pi(np.asarray(pi, dtype=np.float64))
        if not np.allclose(P_pi.sum(axis=1), 1.0):
            raise ValueError("stationary_distribution is for continuing tasks: pi terminates from some state")
        S = self.n_states
        # d (I - P_pi) = 0 and sum(d) = 1: S + 1 equations, of rank S exactly when d is unique.
        A = np.vstack([(np.eye(S) - P_pi).T, np.ones(S)])
        b = np.r_[np.zeros(S), 1.0]
        d, _, rank, _ = np.linalg.lstsq(A, b, rcond=None)
        if rank < S:
            raise ValueError("P_pi has more than one stationary distribution (several recurrent classes)")
        return d

    # ---------------------------------------------------------------- sampling

    def sample_episodes(
        self, pi: np.ndarray, n_episodes: int, rng: np.random.Generator, max_steps: int = 1000
    ) -> Episodes:
        """Sample ``n_episodes`` episodes under pi from mu0, all in lockstep (vectorised over episodes).

        The reward of a step is the expected reward R[s, a] (the MDP stores no reward
        noise), so Monte Carlo returns estimate v_pi exactly in expectation.

        Args:
            pi: the policy pi(a|s), shape ``(S, A)``, a numpy array.
            n_episodes: how many episodes, >= 1.
            rng: the random generator (the only source of randomness).
            max_steps: episodes still running after this many steps are cut
                (``terminated`` False). In a continuing MDP every episode is cut.

        Returns:
            The :class:`Episodes`.
        """
        if n_episodes < 1:
            raise ValueError(f"n_episodes must be >= 1; got {n_episodes}")
        if self.mu0 is None:
            raise ValueError("sample_episodes needs a start distribution: build the MDP with mu0")
        pi = self._check_policy(np.asarray(pi, dtype=np.float64))
        n, k = self.n_states, self.n_actions
        # Next-state distribution with the terminal state as outcome n.
        P_full = np.concatenate([self.P, 1.0 - self.P.sum(-1, keepdims=True)], axis=-1)
        cum_pi, cum_P = np.cumsum(pi, -1), np.cumsum(P_full, -1)
        s = rng.choice(n, size=n_episodes, p=self.mu0)
        alive = np.ones(n_episodes, dtype=bool)
        S, A, Rw, D, T = [], [], [], [], []
        for t in range(max_steps):
            u = rng.random((2, n_episodes))
            a = np.minimum((u[0][:, None] > cum_pi[s]).sum(-1), k - 1)  # inverse-CDF sampling
            s_next = np.minimum((u[1][:, None] > cum_P[s, a]).sum(-1), n)
            term = s_next == n
            cut = ~term & (t == max_steps - 1)
            S.append(np.where(alive, s, -1))
            A.append(a)
            Rw.append(self.R[s, a])
            D.append(alive & (term | cut))
            T.append(alive & term)
            alive = alive & ~term
            if not alive.any():
                break
            s = np.where(alive, s_next, 0)  # finished episodes idle in state 0, masked out
        # (time, episode) -> episode-major order, keeping only the steps of live episodes.
        S_, A_, R_, D_, T_ = (np.stack(x, axis=1) for x in (S, A, Rw, D, T))
        mask = S_ >= 0
        ep = np.broadcast_to(np.arange(n_episodes)[:, None], S_.shape)
        return Episodes(
            ep=ep[mask],
            s=S_[mask],
            a=A_[mask],
            r=R_[mask],
            done=D_[mask],
            terminated=T_[mask],
            n_episodes=n_episodes,
        )


def random_episodic_mdp(
    n_states: int, n_actions: int, seed: int, p_end: float = 0.2, gamma: float = 1.0
) -> FiniteMDP:
    """A random MDP that terminates with probability >= ``p_end`` at every step.

    Each (s, a) ends the episode with a probability drawn from [p_end, 2 p_end]; otherwise
    it moves to a next state drawn from a Dirichlet(1) row. Rewards are uniform in
    [-1, 1], the start distribution is Dirichlet(1). Because every step ends the episode
    with probability at least ``p_end``, every policy terminates, with expected length
    at most 1 / p_end, so even gamma = 1 gives finite values.

    >>> mdp = random_episodic_mdp(4, 3, seed=0)
    >>> mdp.P.shape, bool(np.all(mdp.P.sum(-1) <= 0.8))
    ((4, 3, 4), True)
    """
    if not 0.0 < p_end <= 0.5:
        raise ValueError(f"p_end must lie in (0, 0.5]; got {p_end}")
    rng = np.random.default_rng(seed)
    n, k = n_states, n_actions
    p_stop = rng.uniform(p_end, 2 * p_end, size=(n, k))
    P = rng.dirichlet(np.ones(n), size=(n, k)) * (1 - p_stop)[..., None]
    R = rng.uniform(-1.0, 1.0, size=(n, k))
    mu0 = rng.dirichlet(np.ones(n))
    return FiniteMDP(P=P, R=R, gamma=gamma, mu0=mu0)
