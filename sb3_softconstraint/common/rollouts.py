"""The policy's forward pass of one rollout step, without the per-step cost of torch's ``Distribution`` objects.

SB3's ``ActorCriticPolicy.forward`` builds a ``torch.distributions.Normal`` (validating its arguments) at every
env step, samples it and asks it for the log-probability. With a batch of a few observations, that object costs
as much as the network itself. :func:`rollout_forward` draws the same sample from the same generator with the
same float operations, so the actions, values and log-probabilities equal SB3's bit for bit (tested against
SB3's own ``collect_rollouts``); it falls back to ``policy(obs)`` wherever it cannot say so.
"""

import math

import torch as th
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))


def has_lean_forward(policy: ActorCriticPolicy) -> bool:
    """Whether :func:`rollout_forward` may stand in for ``policy(obs)``: SB3's own forward pass and action
    distribution (a subclass that overrides either keeps its own)."""
    return (
        isinstance(policy, ActorCriticPolicy)
        and type(policy.action_dist) is DiagGaussianDistribution
        and type(policy).forward is ActorCriticPolicy.forward
        and type(policy)._get_action_dist_from_latent is ActorCriticPolicy._get_action_dist_from_latent
    )


def rollout_forward(policy: ActorCriticPolicy, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """(actions, values, log-probabilities) of ``policy(obs)`` for a policy :func:`has_lean_forward` accepts.

    Call it without autograd (``th.inference_mode``). Non-finite means or a non-positive std, which torch's
    ``Normal`` refuses, go through ``policy(obs)`` so that the error is SB3's.
    """
    features = policy.extract_features(obs)
    if policy.share_features_extractor:
        latent_pi, latent_vf = policy.mlp_extractor(features)
    else:
        pi_features, vf_features = features
        latent_pi = policy.mlp_extractor.forward_actor(pi_features)
        latent_vf = policy.mlp_extractor.forward_critic(vf_features)
    values = policy.value_net(latent_vf)
    mean = policy.action_net(latent_pi)
    # DiagGaussianDistribution.proba_distribution, Normal.rsample and Normal.log_prob, operation for operation.
    std = th.ones_like(mean) * policy.log_std.exp()
    if not bool(th.isfinite(mean).all() & (std > 0).all()):
        return policy(obs)
    actions = mean + th.empty_like(mean).normal_() * std
    log_prob = (-((actions - mean) ** 2) / (2 * std**2) - std.log() - _LOG_SQRT_2PI).sum(dim=1)
    return actions.reshape((-1, *policy.action_space.shape)), values, log_prob
