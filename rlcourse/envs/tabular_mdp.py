"""A small episodic MDP whose policy-gradient quantities are all known exactly.

With finitely many states and actions, everything the policy-gradient theorem talks
about is a linear solve away: the value v_pi, the action value q_pi, the expected number
of visits eta(s), the on-policy distribution mu(s) = eta(s) / sum eta, and therefore the
objective J(theta) and its gradient. Lecture 04 uses these exact numbers to check, one
step at a time, what REINFORCE estimates from sampled episodes.

Conventions:

- States 0..n-1 are the non-terminal states. The terminal state is left implicit:
  ``P[s, a]`` is a *sub*-stochastic row, and ``1 - P[s, a].sum()`` is the probability
  that the episode ends (Gymnasium's ``terminated``) after taking ``a`` in ``s``.
  v(terminal) = 0, so it never needs a row of its own.
- ``R[s, a]`` is the (deterministic) reward r(s, a) for taking ``a`` in ``s``.
- The policy is a linear softmax, pi(a|s) = exp(theta^T x(s, a)) / sum_b exp(theta^T x(s, b)),
  with features ``X[s, a]`` of length d. One-hot features x(s, a) = e_{(s, a)} give the
  *tabular* softmax, theta[s, a] = the logit of a in s.
- J(theta) = sum_s mu0(s) v_pi(s): the expected (discounted) return from the start
  distribution mu0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class TabularMDP:
    """An episodic MDP with ``n`` non-terminal states, ``k`` actions and policy features.

    Attributes:
        P: transition probabilities among non-terminal states, shape ``(n, k, n)``; each
            row ``P[s, a]`` sums to at most 1, the rest being the probability of termination.
        R: rewards r(s, a), shape ``(n, k)``.
        mu0: start-state distribution, shape ``(n,)``.
        X: policy features x(s, a), shape ``(n, k, d)``.
        gamma: discount factor in [0, 1]; with gamma = 1 every policy must terminate.
    """

    P: np.ndarray
    R: np.ndarray
    mu0: np.ndarray
    X: np.ndarray
    gamma: float = 1.0

    def __post_init__(self) -> None:
        n, k = self.R.shape
        if self.P.shape != (n, k, n):
            raise ValueError(f"P must have shape (n, k, n) = ({n}, {k}, {n}); got {self.P.shape}")
        if np.any(self.P < 0) or np.any(self.P.sum(-1) > 1 + 1e-12):
            raise ValueError("P[s, a] must be non-negative and sum to at most 1 (the rest is termination)")
        if self.mu0.shape != (n,) or np.any(self.mu0 < 0) or not np.isclose(self.mu0.sum(), 1.0):
            raise ValueError(f"mu0 must be a distribution over the {n} states; got {self.mu0}")
        if self.X.ndim != 3 or self.X.shape[:2] != (n, k):
            raise ValueError(f"X must have shape (n, k, d) = ({n}, {k}, d); got {self.X.shape}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1]; got {self.gamma}")

    @property
    def n_states(self) -> int:
        """Number of non-terminal states n."""
        return self.R.shape[0]

    @property
    def n_actions(self) -> int:
        """Number of actions k."""
        return self.R.shape[1]

    @property
    def n_params(self) -> int:
        """Length d of theta."""
        return self.X.shape[2]


def random_episodic_mdp(
    n_states: int, n_actions: int, seed: int, p_end: float = 0.2, gamma: float = 1.0
) -> TabularMDP:
    """A random MDP with tabular softmax features, terminating w.p. >= ``p_end`` per step.

    Each (s, a) ends the episode with a probability drawn from [p_end, 2 p_end]; otherwise
    it moves to a next state drawn from a Dirichlet(1) row. Rewards are uniform in
    [-1, 1], the start distribution is Dirichlet(1). Because every step ends the episode
    with probability at least ``p_end``, every policy terminates, with expected length
    at most 1 / p_end.

    >>> mdp = random_episodic_mdp(4, 3, seed=0)
    >>> mdp.P.shape, mdp.n_params
    ((4, 3, 4), 12)
    """
    if not 0.0 < p_end <= 0.5:
        raise ValueError(f"p_end must lie in (0, 0.5]; got {p_end}")
    rng = np.random.default_rng(seed)
    n, k = n_states, n_actions
    p_stop = rng.uniform(p_end, 2 * p_end, size=(n, k))
    P = rng.dirichlet(np.ones(n), size=(n, k)) * (1 - p_stop)[..., None]
    R = rng.uniform(-1.0, 1.0, size=(n, k))
    mu0 = rng.dirichlet(np.ones(n))
    X = np.eye(n * k).reshape(n, k, n * k)  # one-hot: the tabular softmax
    return TabularMDP(P=P, R=R, mu0=mu0, X=X, gamma=gamma)


def short_corridor() -> TabularMDP:
    """The short corridor with switched actions (Sutton & Barto 2018, Example 13.1).

    Three non-terminal states in a row, reward -1 per step, gamma = 1. Actions are
    left (0) and right (1); in the second state they are switched (right moves left).
    Right in the third state reaches the goal. All states look the same to the policy:
    x(s, right) = (1, 0), x(s, left) = (0, 1), so the policy is "right with probability p"
    everywhere. The book finds the best p near 0.59, with J about -11.6.
    """
    P = np.zeros((3, 2, 3))
    LEFT, RIGHT = 0, 1
    P[0, LEFT, 0], P[0, RIGHT, 1] = 1.0, 1.0
    P[1, LEFT, 2], P[1, RIGHT, 0] = 1.0, 1.0  # switched
    P[2, LEFT, 1] = 1.0  # P[2, RIGHT] = 0: the episode ends
    X = np.zeros((3, 2, 2))
    X[:, RIGHT, 0], X[:, LEFT, 1] = 1.0, 1.0
    return TabularMDP(P=P, R=-np.ones((3, 2)), mu0=np.array([1.0, 0.0, 0.0]), X=X, gamma=1.0)


def _as_tensor(a: np.ndarray | torch.Tensor) -> torch.Tensor:
    return a if isinstance(a, torch.Tensor) else torch.as_tensor(np.asarray(a), dtype=torch.float64)


def policy(mdp: TabularMDP, theta: np.ndarray | torch.Tensor) -> torch.Tensor:
    """pi(a|s) of the linear softmax, shape ``(n, k)``; differentiable in ``theta``."""
    theta = _as_tensor(theta)
    if theta.shape != (mdp.n_params,):
        raise ValueError(f"theta must have shape ({mdp.n_params},); got {tuple(theta.shape)}")
    return torch.softmax(_as_tensor(mdp.X) @ theta, dim=-1)


def values(mdp: TabularMDP, pi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """v_pi and q_pi by one linear solve: (I - gamma P_pi) v = r_pi, q = r + gamma P v.

    Args:
        mdp: the MDP.
        pi: the policy, shape ``(n, k)`` (a tensor; gradients flow through the solve).

    Returns:
        ``(v, q)`` with shapes ``(n,)`` and ``(n, k)``.
    """
    P, R = _as_tensor(mdp.P), _as_tensor(mdp.R)
    P_pi = torch.einsum("sa,sat->st", pi, P)  # state-to-state transitions under pi
    r_pi = (pi * R).sum(-1)
    eye = torch.eye(mdp.n_states, dtype=P.dtype)
    v = torch.linalg.solve(eye - mdp.gamma * P_pi, r_pi)
    q = R + mdp.gamma * P @ v
    return v, q


def objective(mdp: TabularMDP, theta: np.ndarray | torch.Tensor) -> torch.Tensor:
    """J(theta) = sum_s mu0(s) v_pi(s), exactly; a 0-d tensor, differentiable in ``theta``."""
    v, _ = values(mdp, policy(mdp, theta))
    return _as_tensor(mdp.mu0) @ v


def visits(mdp: TabularMDP, pi: torch.Tensor) -> torch.Tensor:
    """eta(s) = sum_k gamma^k Pr(S_k = s): the expected (discounted) number of visits to s.

    It solves eta = mu0 + gamma P_pi^T eta, the "box on page 199" of Sutton & Barto. With
    gamma = 1, sum_s eta(s) is the expected episode length, the proportionality constant
    of the episodic policy-gradient theorem, and mu(s) = eta(s) / sum eta is the
    on-policy distribution.
    """
    P_pi = torch.einsum("sa,sat->st", pi, _as_tensor(mdp.P))
    eye = torch.eye(mdp.n_states, dtype=P_pi.dtype)
    return torch.linalg.solve(eye - mdp.gamma * P_pi.T, _as_tensor(mdp.mu0))


def exact_gradient(mdp: TabularMDP, theta: np.ndarray | torch.Tensor) -> np.ndarray:
    """grad J(theta) by automatic differentiation through the exact J; shape ``(d,)``."""
    theta = _as_tensor(theta).detach().clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(objective(mdp, theta), theta)
    return grad.numpy()


def closed_form_gradient(mdp: TabularMDP, theta: np.ndarray | torch.Tensor) -> np.ndarray:
    """grad J(theta) from the policy-gradient theorem, in closed form; shape ``(d,)``.

    grad J = sum_s eta(s) sum_a grad pi(a|s) q_pi(s, a), and for the linear softmax
    grad pi(a|s) = pi(a|s) (x(s, a) - xbar(s)) with xbar(s) = sum_b pi(b|s) x(s, b). So

        grad J = sum_s eta(s) sum_a pi(a|s) (x(s, a) - xbar(s)) q_pi(s, a).

    No derivative of eta (the state distribution) appears: that is the theorem.
    """
    with torch.no_grad():
        pi = policy(mdp, theta)
        _, q = values(mdp, pi)
        eta = visits(mdp, pi)
        X = _as_tensor(mdp.X)
        xbar = torch.einsum("sa,sad->sd", pi, X)
        grad_pi = pi[..., None] * (X - xbar[:, None, :])  # (n, k, d)
        return torch.einsum("s,sad,sa->d", eta, grad_pi, q).numpy()


@dataclass(frozen=True)
class Episodes:
    """A batch of sampled episodes, flattened in time order, one episode after another.

    Attributes:
        ep: the episode each step belongs to, shape ``(N,)`` (0, 0, 0, 1, 1, 2, ...).
        s: states S_t, shape ``(N,)``.
        a: actions A_t, shape ``(N,)``.
        r: rewards R_{t+1}, shape ``(N,)``.
        done: True at the last step of each episode, shape ``(N,)``.
        terminated: True where the episode really ended (False where ``max_steps`` cut it).
        n_episodes: the number of episodes.
    """

    ep: np.ndarray
    s: np.ndarray
    a: np.ndarray
    r: np.ndarray
    done: np.ndarray
    terminated: np.ndarray
    n_episodes: int


def sample_episodes(
    mdp: TabularMDP, pi: np.ndarray, n_episodes: int, rng: np.random.Generator, max_steps: int = 1000
) -> Episodes:
    """Sample ``n_episodes`` episodes under ``pi``, all in lockstep (vectorised over episodes).

    Args:
        mdp: the MDP.
        pi: the policy pi(a|s), shape ``(n, k)``, a numpy array.
        n_episodes: how many episodes, >= 1.
        rng: the random generator (the only source of randomness).
        max_steps: episodes still running after this many steps are cut (``terminated``
            False). With a properly terminating MDP this should (almost) never happen.

    Returns:
        The :class:`Episodes`.
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1; got {n_episodes}")
    pi = np.asarray(pi, dtype=np.float64)
    n, k = mdp.n_states, mdp.n_actions
    if pi.shape != (n, k):
        raise ValueError(f"pi must have shape ({n}, {k}); got {pi.shape}")
    # Next-state distribution with the terminal state as outcome n.
    P_full = np.concatenate([mdp.P, 1.0 - mdp.P.sum(-1, keepdims=True)], axis=-1)
    cum_pi, cum_P = np.cumsum(pi, -1), np.cumsum(P_full, -1)
    s = rng.choice(n, size=n_episodes, p=mdp.mu0)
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
        Rw.append(mdp.R[s, a])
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


def score(mdp: TabularMDP, pi: np.ndarray, s: np.ndarray, a: np.ndarray) -> np.ndarray:
    """grad_theta log pi(a|s) = x(s, a) - sum_b pi(b|s) x(s, b) at each (s, a); shape ``(N, d)``."""
    pi = np.asarray(pi, dtype=np.float64)
    xbar = np.einsum("sa,sad->sd", pi, mdp.X)
    return mdp.X[s, a] - xbar[s]


def score_function_estimates(
    mdp: TabularMDP, pi: np.ndarray, episodes: Episodes, weight: np.ndarray
) -> np.ndarray:
    """Each episode's estimate g_i = sum_t grad log pi(A_t|S_t) w_t; shape ``(n_episodes, d)``.

    The weight w_t picks the estimator: the whole return G(tau) at every step, the
    reward-to-go G_t, or G_t - b(S_t). Their mean over episodes estimates grad J.
    """
    weight = np.asarray(weight, dtype=np.float64)
    if weight.shape != episodes.s.shape:
        raise ValueError(f"need one weight per step, shape {episodes.s.shape}; got {weight.shape}")
    terms = score(mdp, pi, episodes.s, episodes.a) * weight[:, None]
    starts = np.flatnonzero(np.r_[True, episodes.ep[1:] != episodes.ep[:-1]])  # episodes are contiguous
    return np.add.reduceat(terms, starts, axis=0)
