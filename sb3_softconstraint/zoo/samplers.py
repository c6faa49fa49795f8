"""Optuna search spaces of our algorithms for rl-zoo3's ``-optimize``: rl-zoo3's TRPO space plus each algorithm's
own parameters."""

from collections.abc import Callable
from typing import Any

import optuna
from rl_zoo3.hyperparams_opt import convert_onpolicy_params, sample_trpo_params

#: the cost-critic layouts a trial chooses between
COST_CRITICS = {"small": [64, 64], "medium": [256, 256]}


def _sample_mmd(trial: optuna.Trial) -> dict[str, Any]:
    """The MMD and cost-critic settings every MMD method shares."""
    return {
        # None: median heuristic; otherwise sigma on the standardised features (whose median distance is ~5-20).
        "bandwidth": trial.suggest_categorical("bandwidth", [None, 2.0, 5.0, 10.0, 20.0]),
        "cost_gae_lambda": trial.suggest_float("cost_gae_lambda", 0.9, 1.0),
        "cost_critic_net_arch": trial.suggest_categorical("cost_critic_net_arch", sorted(COST_CRITICS)),
    }


def _extra_samplers() -> dict[str, Callable[[optuna.Trial], dict[str, Any]]]:
    return {
        "softcon": lambda trial: {
            **_sample_mmd(trial),
            "tolerance": trial.suggest_float("tolerance", 0.01, 1.0, log=True),
            "tolerance_growth": trial.suggest_float("tolerance_growth", 1e-5, 1e-2, log=True),
        },
        "mmd_il": _sample_mmd,
        "penalty": lambda trial: {
            **_sample_mmd(trial),
            "penalty_coef": trial.suggest_float("penalty_coef", 1e-2, 1e2, log=True),
        },
        "penalty_ann": lambda trial: {
            **_sample_mmd(trial),
            "penalty_coef": trial.suggest_float("penalty_coef", 1e-2, 1e2, log=True),
            "penalty_decay": trial.suggest_float("penalty_decay", 0.95, 0.999),
        },
        "pofd": lambda trial: {
            "pofd_coef": trial.suggest_float("pofd_coef", 1e-2, 1.0, log=True),
            "discriminator_learning_rate": trial.suggest_float("discriminator_learning_rate", 1e-5, 1e-3, log=True),
        },
        "pretrain": lambda trial: {"pretrain_epochs": trial.suggest_int("pretrain_epochs", 5, 50)},
    }


def convert_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Trial parameters -> constructor arguments (rl-zoo3's TRPO conversion plus our cost-critic names)."""
    params = convert_onpolicy_params(sampled_params)
    if "cost_critic_net_arch" in params:
        params["cost_critic_net_arch"] = COST_CRITICS[params["cost_critic_net_arch"]]
    return params


def make_sampler(name: str) -> Callable[..., dict[str, Any]]:
    """rl-zoo3's TRPO search space plus the algorithm's own parameters."""
    extra = _extra_samplers()[name]

    def sample(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
        params = sample_trpo_params(trial, n_actions, n_envs, additional_args)
        own = extra(trial)
        if "cost_critic_net_arch" in own:
            own["cost_critic_net_arch"] = COST_CRITICS[own["cost_critic_net_arch"]]
        return {**params, **own}

    return sample
