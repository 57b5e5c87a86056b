"""One call that seeds every random number generator an experiment touches."""

from __future__ import annotations

import contextlib
import random
from collections.abc import Iterator

import gymnasium as gym
import numpy as np


def seed_everything(seed: int, env: gym.Env | None = None) -> np.random.Generator:
    """Seed Python's ``random``, NumPy's global RNG, PyTorch and (optionally) an env.

    Call it once at the top of an experiment. The same seed then gives the same numbers
    on the same machine (PyTorch may still differ across machines and versions).

    Args:
        seed: a non-negative integer.
        env: if given, its first ``reset`` and its action space are seeded too. Later
            resets must be called without a seed, so that the env's generator carries on.

    Returns:
        A fresh ``np.random.Generator`` seeded with ``seed``: pass it explicitly to the
        code that needs randomness, rather than relying on the global state.

    >>> rng = seed_everything(0)
    >>> float(rng.random()) == float(np.random.default_rng(0).random())
    True
    """
    if not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer; got {seed!r}")
    seed = int(seed)
    random.seed(seed)
    np.random.seed(seed % 2**32)  # noqa: NPY002 (the legacy global RNG, for code that uses it)
    try:
        import torch  # imported here: lectures without networks need not load torch
    except ImportError:
        pass
    else:
        torch.manual_seed(seed)
    if env is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return np.random.default_rng(seed)


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run torch on one thread inside the ``with`` block, then restore the caller's count.

    For the course's small networks a second thread costs more in synchronisation than it
    saves, and the thread count also changes the order of floating-point sums, so fixing it
    is part of making a seed give the same run whatever the caller set.
    """
    import torch  # here, like above: lectures without networks need not load torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
