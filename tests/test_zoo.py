"""rl-zoo3 through our launchers: training, every shipped config, enjoy, ``-i``, Optuna (journal, SQLite), plots.

Runs go through ``python -m sb3_softconstraint.zoo.<launcher>`` in subprocesses from the repository root (the
ymls' demo paths are relative to it), on budgets of a few rollouts of 64 steps with a 16-unit network.
"""

import argparse
import math
import os
import pickle
import re
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import pytest
import torch as th
import yaml
from optuna.trial import TrialState
from rl_zoo3 import hyperparams_opt
from rl_zoo3.exp_manager import ExperimentManager
from rl_zoo3.utils import ALGOS

from sb3_softconstraint.shipped import data_dir
from sb3_softconstraint.zoo import register
from sb3_softconstraint.zoo.samplers import COST_CRITICS

REPO = Path(__file__).resolve().parent.parent
HYPERPARAMS_DIR = data_dir("hyperparams")
IDP = "InvertedDoublePendulum-v5"
TASKS = ("MountainCarContinuous-v0", IDP, "Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5")
GUIDED = ("softcon", "mmd_il", "pretrain", "pofd", "penalty", "penalty_ann")
EVERY_ALGO = (*GUIDED, "trpo", "ppo")

TRPO_TINY = [
    "n_steps:64",
    "n_envs:1",
    "batch_size:32",
    "cg_max_steps:3",
    "n_critic_updates:1",
    "policy_kwargs:dict(net_arch=[16])",
]
TINY = {
    **{algo: TRPO_TINY for algo in (*GUIDED, "trpo")},
    "pretrain": [*TRPO_TINY, "pretrain_epochs:1"],
    "pofd": [*TRPO_TINY, "discriminator_steps:1"],
    "ppo": ["n_steps:64", "n_envs:1", "batch_size:32", "n_epochs:1", "policy_kwargs:dict(net_arch=[16])"],
}
#: 3 rollouts of 64 steps (the last one overshoots), so 3 updates, and 3 evaluations (all_plots needs 2 or more,
#: each of 2 or more episodes when there is one run per algorithm)
TINY_STEPS = 130
#: Optuna budget: the sampled n_steps is kept within [64, 256] (see cheap_random_seeds), so 1 to 4 updates
TRIAL_STEPS = 256

register()


def zoo_together(*commands: Sequence[str], timeout: float = 600) -> list[str]:
    """Run ``python -m sb3_softconstraint.zoo.<launcher> args...`` for each ``(launcher, *args)`` at the same time, from
    the repository root; their outputs (stdout and stderr), once all have succeeded."""
    processes = [
        subprocess.Popen(
            [sys.executable, "-m", f"sb3_softconstraint.zoo.{launcher}", *args],
            cwd=REPO,
            env={**os.environ, "MPLBACKEND": "Agg", "MUJOCO_GL": "egl"},
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for launcher, *args in commands
    ]
    outputs = [process.communicate(timeout=timeout)[0] for process in processes]
    failed = [
        f"{' '.join(command)} failed:\n{output[-3000:]}"
        for command, process, output in zip(commands, processes, outputs, strict=True)
        if process.returncode != 0
    ]
    assert not failed, "\n\n".join(failed)
    return outputs


def zoo(launcher: str, *args: str) -> str:
    """Run ``python -m sb3_softconstraint.zoo.<launcher> args`` from the repository root; its stdout and stderr."""
    return zoo_together((launcher, *args))[0]


def train_args(algo: str, log_folder: Path, *extra: str, env: str = IDP) -> list[str]:
    return ["--algo", algo, "--env", env, "-f", str(log_folder), "--seed", "0", *extra, "-params", *TINY[algo]]


def run_folder(log_folder: Path, algo: str, run: int = 1, env: str = IDP) -> Path:
    return log_folder / algo / f"{env}_{run}"


def saved_config(run: Path, env: str = IDP) -> dict:
    with open(run / env / "config.yml") as file:
        return dict(yaml.unsafe_load(file))


def is_cheap(params: dict) -> bool:
    """A trial that trains within seconds: few steps per rollout, few critic minibatches per update."""
    minibatches = math.ceil(params["n_steps"] / params["batch_size"]) * params["n_critic_updates"]
    return 64 <= params["n_steps"] <= 256 and minibatches <= 60


def cheap_random_seeds(algo: str, n_trials: int, count: int) -> list[int]:
    """``--seed`` values whose ``RandomSampler`` draws ``n_trials`` cheap trials from our real search space.

    rl-zoo3 seeds the random sampler with ``--seed`` and its samples override ``-params``, so a test cannot cap
    n_steps or the critic's minibatches otherwise; the draws are replayed here on an in-memory study.
    """
    seeds = []
    for seed in range(10_000):
        study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=seed))
        for _ in range(n_trials):
            trial = study.ask()
            params = hyperparams_opt.HYPERPARAMS_SAMPLER[algo](trial, 1, 1, {})
            study.tell(trial, 0.0)
            if not is_cheap(params):
                break
        else:
            seeds.append(seed)
            if len(seeds) == count:
                return seeds
    raise AssertionError(f"no {count} seeds with {n_trials} cheap trials of {algo}")


def optimize_args(algo: str, log_folder: Path, storage: str, seed: int, n_trials: int = 2) -> list[str]:
    """A tiny ``-optimize``: random sampler, no pruner, one evaluation of one episode per trial."""
    return [
        "--algo", algo, "--env", IDP, "-f", str(log_folder), "-optimize", "--storage", storage, "--study-name", "s",
        "--n-trials", str(n_trials), "--n-evaluations", "1", "--eval-episodes", "1", "-n", str(TRIAL_STEPS),
        "--sampler", "random", "--pruner", "none", "--seed", str(seed), "--no-optim-plots", "-params", "n_envs:1",
    ]  # fmt: skip


def check_model_has_trial_params(model: Any, trial: optuna.trial.FrozenTrial) -> None:
    """The trial's sampled values, through our converter, are the model's constructor arguments."""
    assert model.tolerance == trial.params["tolerance"]
    assert model.tolerance_growth == trial.params["tolerance_growth"]
    assert model.n_steps == 2 ** trial.params["n_steps_pow"]
    assert model.gamma == pytest.approx(1 - trial.params["one_minus_gamma"])
    assert list(model.cost_critic_net_arch) == COST_CRITICS[trial.params["cost_critic_net_arch"]]


def check_trials(study: optuna.Study, n_trials: int) -> None:
    trials = study.get_trials(states=(TrialState.COMPLETE, TrialState.PRUNED))
    assert len(trials) == len(study.trials) >= n_trials
    assert any(trial.state == TrialState.COMPLETE for trial in trials)
    for trial in trials:
        assert {"tolerance", "tolerance_growth", "n_steps_pow", "bandwidth"} <= set(trial.params)


# ---------------------------------------------------------------------------------------------- tiny runs
@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory) -> Path:
    """Every algorithm trained through the launcher on IDP at once (one process each); their log folder."""
    log_folder = tmp_path_factory.mktemp("zoo_logs")
    budget = ("-n", str(TINY_STEPS), "--eval-freq", "64", "--eval-episodes", "2")
    zoo_together(*(("train", *train_args(algo, log_folder, *budget)) for algo in EVERY_ALGO))
    return log_folder


@pytest.mark.parametrize("algo", EVERY_ALGO)
def test_every_algorithm_trains_through_the_launcher(tiny_runs, algo):
    run = run_folder(tiny_runs, algo)
    model = ALGOS[algo].load(run / f"{IDP}.zip")
    assert type(model) is ALGOS[algo]
    assert model.num_timesteps == 3 * 64 and model._n_updates >= 3
    assert (run / IDP / "vecnormalize.pkl").is_file()
    config = saved_config(run)
    # our hyperparams/<algo>.yml was the default configuration: sparse reward to learn from
    assert config["env_wrapper"] == "sb3_softconstraint.envs.SparseReward"
    assert config["policy_kwargs"] == {"net_arch": [16]}  # -params on top of it


def test_enjoy_prints_the_dense_return(tiny_runs):
    output = zoo("enjoy", "--algo", "softcon", "--env", IDP, "-f", str(tiny_runs), "--exp-id", "1", "--no-render",
                 "-n", "200", "--seed", "0")  # fmt: skip
    rewards = [float(value) for value in re.findall(r"^Episode Reward: (-?[\d.]+)$", output, re.M)]
    lengths = [int(value) for value in re.findall(r"^Episode Length (\d+)$", output, re.M)]
    assert len(rewards) == len(lengths) >= 2
    # The sparse reward is at most +1 a step; IDP's dense one is ~9 a step (10 alive bonus minus small penalties).
    for reward, length in zip(rewards, lengths, strict=True):
        assert reward > 5 * length
    mean = float(re.search(r"^Mean reward: (-?[\d.]+)", output, re.M).group(1))
    assert mean == pytest.approx(np.mean(rewards), abs=0.01)


def test_continue_training_keeps_the_learned_state(tiny_runs, tmp_path):
    first_run = run_folder(tiny_runs, "softcon")
    first = ALGOS["softcon"].load(first_run / f"{IDP}.zip")
    yml = yaml.safe_load((HYPERPARAMS_DIR / "softcon.yml").read_text())[IDP]
    assert first.tolerance == yml["tolerance"] and first.current_tolerance_ is not None
    # rl-zoo3 passes the yml's tolerance (d_0) and growth to load() again; the annealed d_k must survive that.
    zoo("train", *train_args("softcon", tmp_path, "-n", "65", "-i", str(first_run / f"{IDP}.zip")))
    final = ALGOS["softcon"].load(run_folder(tmp_path, "softcon") / f"{IDP}.zip")
    new_updates = final._n_updates - first._n_updates
    assert new_updates == 2  # 65 steps: two rollouts of 64, counted on top of the first run's updates
    assert final.current_tolerance_ == pytest.approx(first.current_tolerance_ * (1 + yml["tolerance_growth"]) ** new_updates)
    assert final.tolerance == yml["tolerance"]
    assert final.kernel_bandwidth_ == first.kernel_bandwidth_
    assert final.demos_reference == first.demos_reference


def test_plot_scripts_read_our_logs(tiny_runs, tmp_path):
    results_file = tmp_path / "results"
    _, output = zoo_together(
        ("plots", "plot_train", "--save", str(tmp_path / "train.png"), "--",
         "-a", "softcon", "-e", IDP, "-f", str(tiny_runs), "-w", "2"),
        ("plots", "all_plots", "--save", str(tmp_path / "eval.png"), "--",
         "-a", *EVERY_ALGO, "-e", IDP, "-f", str(tiny_runs), "--no-million", "-o", str(results_file)),
    )  # fmt: skip
    assert (tmp_path / "train.png").stat().st_size > 10_000
    assert (tmp_path / "eval.png").stat().st_size > 10_000
    results = pickle.loads(Path(f"{results_file}.pkl").read_bytes())
    curves = results[IDP]
    assert set(curves) == {f"{algo.upper()}-{tiny_runs}" for algo in EVERY_ALGO}
    # all_plots reads evaluations.npz: the dense returns of the evaluations at 64, 128 and 192 steps
    softcon = curves[f"SOFTCON-{tiny_runs}"]
    evaluations = np.load(run_folder(tiny_runs, "softcon") / "evaluations.npz")
    np.testing.assert_array_equal(softcon["timesteps"], evaluations["timesteps"])
    np.testing.assert_allclose(softcon["mean"], evaluations["results"].mean(axis=1))
    assert "SOFTCON" in output  # its markdown table


# ---------------------------------------------------------------------------------------------- configs
def build_from_config(
    algo: str, task: str, log_folder: Path, custom: dict | None, **manager_kwargs: Any
) -> tuple[Any, ExperimentManager]:
    """What ``train`` does with ``hyperparams/<algo>.yml`` for ``task`` up to the constructed model, one env."""
    manager = ExperimentManager(
        args=argparse.Namespace(),
        algo=algo,
        env_id=task,
        log_folder=str(log_folder),
        hyperparams={"n_envs": 1, **(custom or {})},
        config=str(HYPERPARAMS_DIR / f"{algo}.yml"),
        verbose=0,
        **manager_kwargs,
    )
    model, _ = manager.setup_experiment()
    assert model is not None
    return model, manager


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("algo", EVERY_ALGO)
def test_every_config_builds_its_model(algo, task, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # the ymls name the shipped demos by handle: any folder works
    entries = yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())
    assert task in entries, f"hyperparams/{algo}.yml has no {task}"
    demos = entries[task].get("demos")
    custom = None
    if algo in GUIDED:
        assert demos == task  # the shipped imperfect demo's handle
    else:
        assert demos is None
    model, manager = build_from_config(algo, task, tmp_path, custom)
    try:
        assert type(model) is ALGOS[algo]
        assert model.env.unwrapped.envs[0].spec.id == task
        assert model.get_vec_normalize_env() is not None
        assert model.policy.net_arch == [300, 400]
        if algo in GUIDED and custom is None:
            assert model._resolve_demos().obs.shape[1:] == model.observation_space.shape
        assert manager.n_timesteps == entries[task]["n_timesteps"]
        assert "SparseReturnLogger" in [type(callback).__name__ for callback in manager.callbacks]
    finally:
        model.env.close()


# ---------------------------------------------------------------------------------------------- Optuna
def test_optuna_on_sqlite_then_build_each_trial(tmp_path, monkeypatch):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    (seed,) = cheap_random_seeds("softcon", n_trials=2, count=1)
    zoo("train", *optimize_args("softcon", tmp_path / "tune", storage, seed))
    study = optuna.load_study(study_name="s", storage=storage)
    check_trials(study, n_trials=2)
    monkeypatch.chdir(REPO)
    # What `train --storage ... --study-name s --trial-id <n>` builds (run end to end in test_optuna_postgres),
    # for every trial: rl-zoo3 alone would ignore --trial-id 0.
    for trial in study.trials:
        extra = {"storage": storage, "study_name": "s", "trial_id": trial.number}
        model, _ = build_from_config("softcon", IDP, tmp_path / "best", None, **extra)
        check_model_has_trial_params(model, trial)
        model.env.close()


def constructor_rejecting_first_trial(sample, rejected: Sequence[int]):
    """Our sampler, but the ``rejected`` trials get a value the constructor refuses (before learn() starts)."""

    def sample_or_reject(trial: optuna.Trial, *args) -> dict:
        params = sample(trial, *args)
        return {**params, "tolerance_scale": "not-a-scale"} if trial.number in rejected else params

    return sample_or_reject


def journal_study(storage: str) -> optuna.Study:
    return optuna.load_study(
        study_name="s", storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))
    )


def test_a_programming_error_fails_the_trial_and_ends_the_sweep(tmp_path, monkeypatch):
    """Not a divergence: the trial is FAIL (not PRUNED) with its traceback kept, and the sweep stops there."""
    from rl_zoo3.train import train

    storage = str(tmp_path / "journal.log")  # also the journal-file storage
    (seed,) = cheap_random_seeds("softcon", n_trials=2, count=1)
    sample = hyperparams_opt.HYPERPARAMS_SAMPLER["softcon"]
    monkeypatch.setitem(hyperparams_opt.HYPERPARAMS_SAMPLER, "softcon", constructor_rejecting_first_trial(sample, [0]))
    args = optimize_args("softcon", tmp_path, storage, seed)
    conf = ["--conf-file", str(HYPERPARAMS_DIR / "softcon.yml"), "--num-threads", "1"]
    monkeypatch.setattr(sys, "argv", ["train", *conf, *args])
    with pytest.raises(ValueError, match="tolerance_scale"):
        train()  # rl-zoo3 alone stops here too, but sb3_softconstraint.zoo's old patch pruned the trial and went on
    (trial,) = journal_study(storage).trials
    assert trial.state == TrialState.FAIL
    assert "tolerance_scale" in trial.user_attrs["error"]
    assert trial.user_attrs["traceback"].startswith("Traceback") and "tolerance_scale" in trial.user_attrs["traceback"]


def diverging_first_model(algo: type) -> type:
    """``algo`` whose first instance diverges after its first update: NaN actor weights, so the next rollout's
    Gaussian raises torch's ``ValueError: ... found invalid values: tensor([[nan]])`` inside ``learn()``."""

    class DivergingFirstModel(algo):
        built = 0

        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.diverges = DivergingFirstModel.built == 0
            DivergingFirstModel.built += 1

        def train(self) -> None:
            super().train()
            if self.diverges:
                with th.no_grad():
                    self.policy.action_net.weight.fill_(math.nan)

    return DivergingFirstModel


def test_a_diverged_trial_is_pruned_and_the_sweep_goes_on(tmp_path, monkeypatch):
    from rl_zoo3.train import train

    storage = str(tmp_path / "journal.log")
    (seed,) = cheap_random_seeds("softcon", n_trials=2, count=1)
    monkeypatch.setitem(ALGOS, "softcon", diverging_first_model(ALGOS["softcon"]))
    args = optimize_args("softcon", tmp_path, storage, seed)
    conf = ["--conf-file", str(HYPERPARAMS_DIR / "softcon.yml"), "--num-threads", "1"]
    monkeypatch.setattr(sys, "argv", ["train", *conf, *args])
    train()
    study = journal_study(storage)
    assert [trial.state for trial in study.trials] == [TrialState.PRUNED, TrialState.COMPLETE]
    assert "nan" in study.trials[0].user_attrs["error"] and "traceback" not in study.trials[0].user_attrs


class _Manager:
    """Stands for rl-zoo3's ExperimentManager: ``objective(self, trial)`` raises what ``learn()`` would."""

    def __init__(self, error: BaseException | None, as_rl_zoo3_does: bool):
        self.error, self.as_rl_zoo3_does = error, as_rl_zoo3_does

    def objective(self, trial: optuna.Trial) -> float:
        trial.suggest_float("x", 0.0, 1.0)
        if self.error is None:
            raise optuna.TrialPruned()  # the pruner's own decision
        if self.as_rl_zoo3_does:  # rl-zoo3 turns every AssertionError / ValueError of learn() into TrialPruned
            try:
                raise self.error
            except (AssertionError, ValueError) as error:
                raise optuna.TrialPruned() from error
        raise self.error


DIVERGENCES = [
    ValueError("Expected parameter loc (Tensor of shape (1, 1)) ... but found invalid values:\ntensor([[nan]])"),
    AssertionError("non-finite MMD^2"),
    RuntimeError("probability tensor contains either `inf`, `nan` or element < 0"),
    ValueError("Found an array with inf values"),
    FloatingPointError("overflow encountered in exp"),
]
PROGRAMMING_ERRORS = [
    RuntimeError("Expected all tensors to be on the same device, but found at least two devices, cuda:0 and cpu!"),
    TypeError("'str' object cannot be interpreted as an integer"),
    ValueError("tolerance_scale must be 'initial' or 'absolute', got 'not-a-scale'"),
    AssertionError("flat_view() is for the (n_steps, n_envs) layout, before get()"),
    KeyError("information"),  # "inf" inside a word is not a non-finite value
]


def _run_sweep(manager: _Manager, study: optuna.Study, n_trials: int = 2) -> None:
    """``study.optimize`` as rl-zoo3 calls it (no ``catch``) on the patched objective."""
    from sb3_softconstraint.zoo.registration import surviving_trial_errors

    objective = surviving_trial_errors(type(manager).objective)
    study.optimize(lambda trial: objective(manager, trial), n_trials=n_trials)


@pytest.mark.parametrize("as_rl_zoo3_does", [False, True])
@pytest.mark.parametrize("error", DIVERGENCES, ids=lambda error: type(error).__name__)
def test_divergences_prune_and_the_sweep_goes_on(error, as_rl_zoo3_does):
    if as_rl_zoo3_does and not isinstance(error, AssertionError | ValueError):
        pytest.skip("rl-zoo3 converts only AssertionError and ValueError")
    study = optuna.create_study(direction="maximize")
    _run_sweep(_Manager(error, as_rl_zoo3_does), study)
    assert [trial.state for trial in study.trials] == [TrialState.PRUNED] * 2
    assert all(str(error) in trial.user_attrs["error"] for trial in study.trials)
    assert all("traceback" not in trial.user_attrs for trial in study.trials)


@pytest.mark.parametrize("as_rl_zoo3_does", [False, True])
@pytest.mark.parametrize("error", PROGRAMMING_ERRORS, ids=lambda error: type(error).__name__)
def test_programming_errors_fail_the_trial_with_their_traceback(error, as_rl_zoo3_does):
    if as_rl_zoo3_does and not isinstance(error, AssertionError | ValueError):
        pytest.skip("rl-zoo3 converts only AssertionError and ValueError")
    study = optuna.create_study(direction="maximize")
    with pytest.raises(type(error)) as raised:
        _run_sweep(_Manager(error, as_rl_zoo3_does), study)
    assert raised.value is error  # the original error, not a TrialPruned, ends the sweep
    (trial,) = study.trials
    assert trial.state == TrialState.FAIL
    assert trial.user_attrs["error"] == f"{type(error).__name__}: {error}"
    assert trial.user_attrs["traceback"].startswith("Traceback")
    assert "raise self.error" in trial.user_attrs["traceback"]


def test_the_pruners_own_decision_stays_pruned():
    study = optuna.create_study(direction="maximize")
    _run_sweep(_Manager(None, as_rl_zoo3_does=False), study)
    assert [trial.state for trial in study.trials] == [TrialState.PRUNED] * 2
    assert all("error" not in trial.user_attrs for trial in study.trials)
