"""Our algorithms in rl-zoo3's registries, their Optuna search spaces, and the shipped hyperparameter files as the
default configuration.

rl-zoo3 has no plugin mechanism: ``ALGOS`` (shared by train, the experiment manager, enjoy and
record_video) and the Optuna ``HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER`` are plain dicts, so
:func:`register` inserts into them before a zoo entry point parses its arguments. The launchers
(:mod:`sb3_softconstraint.zoo.train`, ``.enjoy``, ``.record_video``) call it and default ``--conf-file`` to
the shipped ``hyperparams/<algo>.yml`` (:func:`sb3_softconstraint.shipped.hyperparams_file`).
"""

import functools
import os
import sys
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import optuna
from rl_zoo3 import hyperparams_opt, utils
from rl_zoo3.exp_manager import ExperimentManager
from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_softconstraint import shipped
from sb3_softconstraint.baselines import AnnealedMMDPenaltyTRPO, MMDImitation, MMDPenaltyTRPO, POfD, PretrainedTRPO
from sb3_softconstraint.softcon import SoftConstraintTRPO
from sb3_softconstraint.zoo.samplers import convert_params, make_sampler

ALGORITHMS: dict[str, type[BaseAlgorithm]] = {
    "softcon": SoftConstraintTRPO,
    "mmd_il": MMDImitation,
    "pretrain": PretrainedTRPO,
    "pofd": POfD,
    "penalty": MMDPenaltyTRPO,
    "penalty_ann": AnnealedMMDPenaltyTRPO,
}


def surviving_trial_errors(objective: Callable[[Any, optuna.Trial], float]) -> Callable[[Any, optuna.Trial], float]:
    """``ExperimentManager.objective`` that prunes a trial on any error instead of ending the whole sweep.

    rl-zoo3 prunes only an ``AssertionError`` / ``ValueError`` raised inside ``learn()``; an error while building
    the model (e.g. a sampled combination the constructor rejects) or any other error in ``learn()`` propagates
    out of ``study.optimize`` and stops every remaining trial of that worker. Here such a trial is pruned, like
    rl-zoo3's own NaN trials, with its error kept in the trial's ``error`` user attribute.
    """

    @functools.wraps(objective)
    def objective_or_prune(self: Any, trial: optuna.Trial) -> float:
        try:
            return objective(self, trial)
        except optuna.TrialPruned:
            raise
        except Exception as error:
            traceback.print_exc()
            trial.set_user_attr("error", f"{type(error).__name__}: {error}")
            raise optuna.TrialPruned(f"trial {trial.number} failed: {error!r}") from error

    objective_or_prune.survives_trial_errors = True  # type: ignore[attr-defined]
    return objective_or_prune


def loading_trial_zero(read: Callable[[Any], tuple[dict, dict]]) -> Callable[[Any], tuple[dict, dict]]:
    """``ExperimentManager.read_hyperparameters`` that honours ``--trial-id 0``.

    rl-zoo3 loads a trial's parameters under ``if self.trial_id:``, so the study's first trial (number 0) is
    silently ignored and the yml's values are trained instead. Here trial 0 is loaded with the same precedence
    (yml < trial < ``-params``).
    """

    @functools.wraps(read)
    def read_hyperparameters(self: Any) -> tuple[dict, dict]:
        if self.trial_id == 0 and self.storage and self.study_name:
            print("Loading trial 0 from the Optuna study...")
            trial_params = self.load_trial(self.storage, self.study_name, 0)
            self.custom_hyperparams = {**trial_params, **(self.custom_hyperparams or {})}
        return read(self)

    read_hyperparameters.loads_trial_zero = True  # type: ignore[attr-defined]
    return read_hyperparameters


def register() -> None:
    """Insert our algorithms into rl-zoo3's registries; keep a failing Optuna trial from ending the sweep and make
    ``--trial-id 0`` load trial 0 (idempotent)."""
    utils.ALGOS.update(ALGORITHMS)
    for name in ALGORITHMS:
        hyperparams_opt.HYPERPARAMS_SAMPLER[name] = make_sampler(name)
        hyperparams_opt.HYPERPARAMS_CONVERTER[name] = convert_params
    if not getattr(ExperimentManager.objective, "survives_trial_errors", False):
        ExperimentManager.objective = surviving_trial_errors(ExperimentManager.objective)  # type: ignore[method-assign]
    if not getattr(ExperimentManager.read_hyperparameters, "loads_trial_zero", False):
        ExperimentManager.read_hyperparameters = loading_trial_zero(ExperimentManager.read_hyperparameters)  # type: ignore[method-assign]


def default_conf_file(argv: list[str]) -> list[str]:
    """``argv`` with ``--conf-file hyperparams/<algo>.yml`` added when the user gave none and we ship one."""
    if any(arg in ("-conf", "--conf-file") or arg.startswith("--conf-file=") for arg in argv):
        return argv
    algo = "ppo"
    for index, arg in enumerate(argv):
        if arg == "--algo" and index + 1 < len(argv):
            algo = argv[index + 1]
        elif arg.startswith("--algo="):
            algo = arg.split("=", 1)[1]
    path = shipped.hyperparams_file(algo)
    if path is None:
        return argv
    # relative inside the working directory (a checkout), so the run's logs do not name the machine's folders
    inside = path.resolve().is_relative_to(Path.cwd().resolve())
    return [*argv, "--conf-file", os.path.relpath(path) if inside else str(path)]


def default_num_threads(argv: list[str]) -> list[str]:
    """``argv`` with ``--num-threads 1`` unless given: these MLPs are fastest on one torch thread, and two
    threads fighting over the cores with the simulator made TRPO's Fisher products 20x slower here."""
    if any(arg == "--num-threads" or arg.startswith("--num-threads=") for arg in argv):
        return argv
    return [*argv, "--num-threads", "1"]


def run_zoo_entry_point(entry_point: Callable[[], Any], add_conf_file: bool = True, add_num_threads: bool = True) -> Any:
    """Register, default the configuration to our ``hyperparams/`` and torch to one thread, and hand over."""
    register()
    argv = default_num_threads(sys.argv[1:]) if add_num_threads else sys.argv[1:]
    if add_conf_file:
        argv = default_conf_file(argv)
    sys.argv = [sys.argv[0], *argv]
    return entry_point()
