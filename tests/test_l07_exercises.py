"""Lecture 07's exercise checks pass the references and fail plausible wrong answers."""

from __future__ import annotations

import math

import pytest
import torch
from torch.nn import functional as F

from rlcourse.algos.sac import sac_actor_loss, temperature_loss
from rlcourse.algos.td3 import td3_target
from rlcourse.blocks.policies import squashed_gaussian_log_prob
from rlcourse.blocks.target_networks import polyak_update
from rlcourse.course.exercise import run_in_process
from rlcourse.course.exercises import get_exercise


def _score(exercise_id, fn):
    ex = get_exercise(exercise_id)
    cases = ex.grading_cases(0, 3, b"test", "student")
    return run_in_process(ex, fn, cases)


@pytest.mark.parametrize(
    "exercise_id, reference",
    [
        ("l07.squashed_gaussian_log_prob", squashed_gaussian_log_prob),
        ("l07.td3_target", td3_target),
        ("l07.sac_actor_loss", sac_actor_loss),
        ("l07.temperature_loss", temperature_loss),
        ("l07.polyak_update", polyak_update),
    ],
)
def test_references_pass(exercise_id, reference):
    result = _score(exercise_id, reference)
    assert result.n_passed == len(result.results)


# -- wrong answers, each must fail at least one public case ------------------------------


def naive_log_prob(u, mu, log_std, scale):
    logp_u = torch.distributions.Normal(mu, log_std.exp()).log_prob(u).sum(-1)
    return logp_u - (torch.log(1 - torch.tanh(u) ** 2) + torch.log(scale)).sum(-1)


def uncorrected_log_prob(u, mu, log_std, scale):
    return torch.distributions.Normal(mu, log_std.exp()).log_prob(u).sum(-1)


def wrong_sign_log_prob(u, mu, log_std, scale):
    logp_u = torch.distributions.Normal(mu, log_std.exp()).log_prob(u).sum(-1)
    log_det = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u)) + torch.log(scale)
    return logp_u + log_det.sum(-1)


def td3_max(r, terminated, gamma, next_obs, pi_targ, q_targ, noise, noise_clip, low, high):
    a = (pi_targ(next_obs) + noise.clamp(-noise_clip, noise_clip)).clamp(low, high)
    q1, q2 = q_targ(next_obs, a)
    return r + gamma * (1 - terminated.float()) * torch.maximum(q1, q2)


def td3_no_noise(r, terminated, gamma, next_obs, pi_targ, q_targ, noise, noise_clip, low, high):
    return td3_target(r, terminated, gamma, next_obs, pi_targ, q_targ, 0 * noise, noise_clip, low, high)


def td3_unclipped_noise(r, terminated, gamma, next_obs, pi_targ, q_targ, noise, noise_clip, low, high):
    return td3_target(r, terminated, gamma, next_obs, pi_targ, q_targ, noise, 1e9, low, high)


def td3_through_termination(r, terminated, gamma, next_obs, pi_targ, q_targ, noise, noise_clip, low, high):
    return td3_target(
        r, torch.zeros_like(terminated), gamma, next_obs, pi_targ, q_targ, noise, noise_clip, low, high
    )


def actor_wrong_alpha_sign(obs, pi, q, alpha):
    a, logp = pi(obs).rsample_with_log_prob()
    return (-alpha * logp - torch.minimum(*q(obs, a))).mean(), logp.detach()


def actor_without_rsample(obs, pi, q, alpha):
    dist = pi(obs)
    a = dist.sample()
    logp = dist.log_prob(a)
    return (alpha * logp - torch.minimum(*q(obs, a))).mean(), logp.detach()


def temperature_wrong_sign(log_alpha, logp, target_entropy):
    return (log_alpha * (logp + target_entropy).detach()).mean()


def temperature_no_detach(log_alpha, logp, target_entropy):
    return -(log_alpha * (logp + target_entropy)).mean()


def polyak_swapped(target, online, tau):
    with torch.no_grad():
        for pt, p in zip(target.parameters(), online.parameters(), strict=True):
            pt.copy_((1 - tau) * p + tau * pt)


def polyak_on_online(target, online, tau):
    with torch.no_grad():
        for pt, p in zip(target.parameters(), online.parameters(), strict=True):
            p.copy_(tau * p + (1 - tau) * pt)


@pytest.mark.parametrize(
    "exercise_id, wrong",
    [
        ("l07.squashed_gaussian_log_prob", naive_log_prob),
        ("l07.squashed_gaussian_log_prob", uncorrected_log_prob),
        ("l07.squashed_gaussian_log_prob", wrong_sign_log_prob),
        ("l07.td3_target", td3_max),
        ("l07.td3_target", td3_no_noise),
        ("l07.td3_target", td3_unclipped_noise),
        ("l07.td3_target", td3_through_termination),
        ("l07.sac_actor_loss", actor_wrong_alpha_sign),
        ("l07.sac_actor_loss", actor_without_rsample),
        ("l07.temperature_loss", temperature_wrong_sign),
        ("l07.temperature_loss", temperature_no_detach),
        ("l07.polyak_update", polyak_swapped),
        ("l07.polyak_update", polyak_on_online),
    ],
    ids=lambda x: getattr(x, "__name__", x),
)
def test_wrong_answers_fail(exercise_id, wrong):
    result = _score(exercise_id, wrong)
    public = [r for r in result.results if not r.case.hidden]
    assert not all(r.passed for r in public), f"{wrong.__name__} passed every public case"
