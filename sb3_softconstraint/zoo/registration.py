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
import re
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


#: what a divergence's message shows: a non-finite value (torch's "found invalid values: tensor([[nan], ...",
#: SB3's VecCheckNan, "probability tensor contains either `inf`, `nan` or element < 0", our own non-finite checks)
_NON_FINITE = re.compile(r"\b(nan|inf|infinity)\b|non-?finite|not finite", re.IGNORECASE)


def is_divergence(error: BaseException) -> bool:
    """Whether ``error`` is a numerical divergence (non-finite values), the one failure a sweep expects.

    A :class:`FloatingPointError` (numpy's ``seterr(all="raise")``) always is; any other exception is when its
    message shows a non-finite value. Everything else (a ``TypeError``, a device mismatch, a constructor rejecting
    a sampled value, an ``AssertionError`` about shapes) is a programming error.
    """
    return isinstance(error, FloatingPointError) or bool(_NON_FINITE.search(str(error)))


def surviving_trial_errors(objective: Callable[[Any, optuna.Trial], float]) -> Callable[[Any, optuna.Trial], float]:
    """``ExperimentManager.objective`` that prunes only diverged trials and fails a trial on any other error.

    rl-zoo3 prunes a trial on any ``AssertionError`` / ``ValueError`` raised inside ``learn()`` (meant for the NaNs
    some sampled hyperparameters produce), so a programming error of that type would pass for an unlucky sample,
    and a sweep broken by a bug would read as a study of pruned trials. Here:

    - a divergence (:func:`is_divergence`: non-finite values), whether rl-zoo3 already turned it into
      ``TrialPruned`` or it escaped from model construction, evaluation or another exception type, prunes the
      trial, its error kept in the trial's ``error`` user attribute;
    - a ``TrialPruned`` without a cause (the pruner's own decision) stays pruned;
    - anything else fails the trial: its traceback is printed, stored in the trial's ``traceback`` user
      attribute (``error`` holds the one-line summary), logged by Optuna with the trial's parameters, and the
      exception ends the sweep, as an error in ``study.optimize`` does (rl-zoo3 passes no ``catch``).

    Ending the sweep is deliberate: a programming error mostly recurs on every trial (a device mismatch, a
    constructor rejecting what the sampler proposes), so going on would only spend the budget on failures, and
    under ``--max-total-trials`` (whose ``MaxTrialsCallback`` counts complete, running and pruned trials, not
    failed ones) it would never end. The FAIL trial stays in the storage; fix the bug and rerun with the same
    ``--storage``/``--study-name`` to go on (an in-memory study without ``--storage`` is lost, as with any error).
    """

    @functools.wraps(objective)
    def objective_pruning_divergences(self: Any, trial: optuna.Trial) -> float:
        try:
            return objective(self, trial)
        except optuna.TrialPruned as pruned:
            cause = pruned.__cause__
            if cause is None or is_divergence(cause):
                if cause is not None:
                    trial.set_user_attr("error", f"{type(cause).__name__}: {cause}")
                raise
            # rl-zoo3 prunes every AssertionError / ValueError of learn(): this one is not a divergence.
            error: BaseException = cause
        except Exception as raised:
            error = raised
        summary = f"{type(error).__name__}: {error}"
        if is_divergence(error):
            trial.set_user_attr("error", summary)
            raise optuna.TrialPruned(f"trial {trial.number} diverged: {summary}") from error
        trial.set_user_attr("error", summary)
        trial.set_user_attr("traceback", "".join(traceback.format_exception(error)))
        traceback.print_exception(error)
        raise error

    objective_pruning_divergences.prunes_only_divergences = True  # type: ignore[attr-defined]
    return objective_pruning_divergences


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
    """Insert our algorithms into rl-zoo3's registries; prune only diverged Optuna trials (any other error fails the
    trial) and make ``--trial-id 0`` load trial 0 (idempotent)."""
    utils.ALGOS.update(ALGORITHMS)
    for name in ALGORITHMS:
        hyperparams_opt.HYPERPARAMS_SAMPLER[name] = make_sampler(name)
        hyperparams_opt.HYPERPARAMS_CONVERTER[name] = convert_params
    if not getattr(ExperimentManager.objective, "prunes_only_divergences", False):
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
    if getattr(sys, "orig_argv", None) and sys.orig_argv[0] == sys.executable:
        # rl-zoo3 writes sys.orig_argv into the run's command.txt: "python", not this interpreter's path on this machine
        sys.orig_argv = ["python", *sys.orig_argv[1:]]
    return entry_point()
