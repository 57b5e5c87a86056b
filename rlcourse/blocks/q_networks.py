"""Q-networks for DQN and its extensions: bodies (MLP, Nature CNN), noisy layers, heads.

A Q-network here is ``body -> torso -> head``:

- body: turns an observation into a feature vector (identity for vector observations;
  the Nature CNN's three conv layers for 84x84x4 Atari frames);
- torso: fully connected hidden layers with ReLU (the MLP's hidden layers; the Nature
  CNN's 512-unit dense layer);
- head: one output per action (and per atom, for the distributional C51 head), either
  plain or dueling (a value stream and an advantage stream).

With ``noisy=True`` every fully connected layer is a :class:`NoisyLinear`, as in Rainbow.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from rlcourse.blocks.networks import mlp


class NoisyLinear(nn.Module):
    """A linear layer with learned, factorized Gaussian weight noise (Fortunato et al. 2018).

    y = (mu_w + sigma_w * eps_w) x + (mu_b + sigma_b * eps_b), with the factorized noise
    eps_w = f(eps_out) f(eps_in)^T, eps_b = f(eps_out), f(x) = sign(x) sqrt(|x|), and
    eps_in, eps_out standard normal: p + q random numbers per draw instead of p q.
    The noise is redrawn by :meth:`reset_noise`; in ``eval()`` mode the layer uses the
    means only (the greedy policy).

    Args:
        in_features: p, the input width.
        out_features: q, the output width.
        sigma0: the initial noise scale; sigma starts at sigma0 / sqrt(p) (paper: 0.5).
    """

    def __init__(self, in_features: int, out_features: int, sigma0: float = 0.5) -> None:
        super().__init__()
        self.in_features, self.out_features = in_features, out_features
        bound = 1.0 / math.sqrt(in_features)
        self.mu_w = nn.Parameter(torch.empty(out_features, in_features).uniform_(-bound, bound))
        self.mu_b = nn.Parameter(torch.empty(out_features).uniform_(-bound, bound))
        self.sigma_w = nn.Parameter(torch.full((out_features, in_features), sigma0 * bound))
        self.sigma_b = nn.Parameter(torch.full((out_features,), sigma0 * bound))
        self.register_buffer("eps_w", torch.zeros(out_features, in_features))
        self.register_buffer("eps_b", torch.zeros(out_features))
        self.reset_noise()

    @staticmethod
    def _f(x: torch.Tensor) -> torch.Tensor:
        return x.sign() * x.abs().sqrt()

    @torch.no_grad()
    def reset_noise(self) -> None:
        """Draw new noise eps_w, eps_b."""
        eps_in = self._f(torch.randn(self.in_features))
        eps_out = self._f(torch.randn(self.out_features))
        self.eps_w.copy_(torch.outer(eps_out, eps_in))
        self.eps_b.copy_(eps_out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return nn.functional.linear(x, self.mu_w, self.mu_b)
        w = self.mu_w + self.sigma_w * self.eps_w
        b = self.mu_b + self.sigma_b * self.eps_b
        return nn.functional.linear(x, w, b)


def nature_cnn_body(in_channels: int = 4) -> nn.Sequential:
    """The Nature DQN's convolutions (Mnih et al. 2015): 84x84xC frames -> 3136 features.

    32 filters 8x8 stride 4 (-> 20x20), 64 filters 4x4 stride 2 (-> 9x9), 64 filters 3x3
    stride 1 (-> 7x7), each followed by ReLU; 64 * 7 * 7 = 3136 features. Pixels arrive
    as uint8 in [0, 255] and are scaled to [0, 1] first.
    """
    return nn.Sequential(
        _Scale(1.0 / 255.0),
        nn.Conv2d(in_channels, 32, kernel_size=8, stride=4),
        nn.ReLU(),
        nn.Conv2d(32, 64, kernel_size=4, stride=2),
        nn.ReLU(),
        nn.Conv2d(64, 64, kernel_size=3, stride=1),
        nn.ReLU(),
        nn.Flatten(),
    )


class _Scale(nn.Module):
    def __init__(self, c: float) -> None:
        super().__init__()
        self.c = c

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.float() * self.c


def dueling_aggregate(v: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Q(s, a) = V(s) + (A(s, a) - mean_a' A(s, a')), Wang et al. 2016, eq. 9.

    V and A are not identifiable from Q alone (add c to V and subtract it from A); forcing
    the advantages to average zero pins them down, and V(s) becomes the mean of Q(s, .).
    Subtracting the mean rather than the max (eq. 8) is what the paper uses in practice:
    it changes more smoothly.

    Args:
        v: the state values, shape ``(B, 1)`` (or ``(B, 1, n_atoms)`` for C51 logits).
        a: the advantages, shape ``(B, n_actions)`` (or ``(B, n_actions, n_atoms)``).

    Returns:
        Q, the shape of ``a``.

    >>> dueling_aggregate(torch.tensor([[1.0]]), torch.tensor([[2.0, 0.0, 1.0]]))
    tensor([[2., 0., 1.]])
    """
    if v.dim() != a.dim() or v.shape[1] != 1 or v.shape[0] != a.shape[0]:
        raise ValueError(f"v must have shape (B, 1, ...) matching a's (B, A, ...); got {v.shape}, {a.shape}")
    return v + a - a.mean(dim=1, keepdim=True)


class QNetwork(nn.Module):
    """Observation -> Q(s, .) (shape ``(B, A)``), or per-action atom logits ``(B, A, n_atoms)``.

    :meth:`q_values` gives Q(s, .) for either head: for C51 the expectation
    sum_i z_i p_i(s, .) over the atoms z (the ``support`` buffer).

    Args:
        body: observation -> features (``nn.Identity()`` for vector observations).
        n_features: the width of the body's output.
        hidden: widths of the fully connected torso layers (ReLU after each).
        n_actions: |A|.
        dueling: a value and an advantage stream combined by :func:`dueling_aggregate`.
        noisy: every fully connected layer a :class:`NoisyLinear`.
        n_atoms: 1 for an expected-value head; > 1 for C51's distribution over atoms.
        sigma0: the noisy layers' initial noise scale.
        v_min: the lowest atom z_0 of a distributional head.
        v_max: the highest atom z_{N-1}; the atoms are evenly spaced in between.

    >>> net = QNetwork(nn.Identity(), 4, (8,), 2, n_atoms=3, v_min=0.0, v_max=2.0)
    >>> net(torch.zeros(5, 4)).shape, net.q_values(torch.zeros(5, 4)).shape, net.support.tolist()
    (torch.Size([5, 2, 3]), torch.Size([5, 2]), [0.0, 1.0, 2.0])
    """

    def __init__(
        self,
        body: nn.Module,
        n_features: int,
        hidden: tuple[int, ...],
        n_actions: int,
        dueling: bool = False,
        noisy: bool = False,
        n_atoms: int = 1,
        sigma0: float = 0.5,
        v_min: float = -10.0,
        v_max: float = 10.0,
    ) -> None:
        super().__init__()
        self.n_actions, self.n_atoms, self.dueling = n_actions, n_atoms, dueling
        if n_atoms > 1:  # the atoms z_i = v_min + i (v_max - v_min) / (N - 1)
            self.register_buffer("support", torch.linspace(v_min, v_max, n_atoms))
        self.body = body
        if hidden:
            torso = mlp([n_features, *hidden], activation=nn.ReLU)
            self.torso = nn.Sequential(*torso, nn.ReLU())  # mlp leaves its last layer linear
        else:
            self.torso = nn.Identity()
        width = hidden[-1] if hidden else n_features
        self.head_a = nn.Linear(width, n_actions * n_atoms)
        self.head_v = nn.Linear(width, n_atoms) if dueling else None
        if noisy:
            _make_noisy(self, sigma0)
        self.noisy_layers = [m for m in self.modules() if isinstance(m, NoisyLinear)]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.torso(self.body(obs))
        a = self.head_a(h)
        if self.n_atoms > 1:
            a = a.view(-1, self.n_actions, self.n_atoms)
        if self.head_v is None:
            return a
        v = self.head_v(h).view(-1, 1, self.n_atoms) if self.n_atoms > 1 else self.head_v(h)
        return dueling_aggregate(v, a)

    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Q(s, .) of a batch, ``(B, A)``: the output itself, or for C51 sum_i z_i p_i(s, .)."""
        out = self(obs)
        if self.n_atoms > 1:
            return (out.softmax(dim=-1) * self.support).sum(dim=-1)
        return out

    @property
    def noisy(self) -> bool:
        """Whether the network has noisy layers (then its noise is the exploration)."""
        return bool(self.noisy_layers)

    def reset_noise(self) -> None:
        """Redraw the noise of every noisy layer (a no-op without them)."""
        for m in self.noisy_layers:
            m.reset_noise()


def _make_noisy(module: nn.Module, sigma0: float) -> None:
    """Replace every ``nn.Linear`` inside ``module`` by a :class:`NoisyLinear` of the same shape."""
    for name, child in module.named_children():
        if isinstance(child, nn.Linear):
            setattr(module, name, NoisyLinear(child.in_features, child.out_features, sigma0))
        else:
            _make_noisy(child, sigma0)
