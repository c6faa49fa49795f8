"""The benchmark harness: run specifications, resumability and the report (on synthetic finished runs)."""

import argparse
import csv
import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import pair_count

from sb3_softconstraint import shipped
from sb3_softconstraint.paper import TABLE1 as PAPER_TABLE1
from sb3_softconstraint.paper import TABLE1_ALGOS
from sb3_softconstraint.tools.benchmark import execution
from sb3_softconstraint.tools.benchmark import main as benchmark_main
from sb3_softconstraint.tools.benchmark import report as reporting
from sb3_softconstraint.tools.benchmark import run as benchmark
from sb3_softconstraint.tools.benchmark import worker as grid_worker
from sb3_softconstraint.tools.benchmark.execution import RunInProgress, execute, final_evaluation
from sb3_softconstraint.tools.benchmark.grid import Grid, local_storage
from sb3_softconstraint.tools.benchmark.report import report
from sb3_softconstraint.tools.benchmark.run import build_specs
from sb3_softconstraint.tools.benchmark.spec import RunSpec, zoo_run_folder
from sb3_softconstraint.tools.benchmark.status import format_summary, summary


def spec_args(tmp_path, **overrides) -> argparse.Namespace:
    defaults = dict(
        preset="table1", algos=TABLE1_ALGOS, envs=["InvertedDoublePendulum-v5"], seeds=[0, 1], budget=1000,
        params=[], variant=None, out=str(tmp_path),
        # what `benchmark run` reads beyond the specs
        eval_freq=None, eval_episodes=1, final_episodes=1, workers=1, max_runs=None, no_start_after=None,
        storage=None, study="benchmark", retry_failed=False, heartbeat_interval=20, grace_period=120, max_retry=3,
    )  # fmt: skip
    return argparse.Namespace(**{**defaults, **overrides})


def test_table1_specs_cover_every_method_seed_and_task(tmp_path):
    specs = build_specs(spec_args(tmp_path, envs=["InvertedDoublePendulum-v5", "Hopper-v5"]))
    assert len(specs) == 7 * 2 * 2 and len({spec.run_id for spec in specs}) == len(specs)
    assert {spec.algo for spec in specs} == set(PAPER_TABLE1)
    overridden = build_specs(spec_args(tmp_path, algos=["softcon"], params=["tolerance:0.5", "tolerance_scale:initial"]))
    assert overridden[0].params == {"tolerance": 0.5, "tolerance_scale": "initial"}
    assert overridden[0].variant == "tolerance=0.5,tolerance_scale=initial"
    named = build_specs(spec_args(tmp_path, algos=["softcon"], params=["policy_kwargs:dict(net_arch=[64])"], variant="small"))
    assert named[0].variant == "small" and named[0].params == {"policy_kwargs": "dict(net_arch=[64])"}
    with pytest.raises(ValueError, match="--variant NAME"):
        build_specs(spec_args(tmp_path, algos=["softcon"], params=["policy_kwargs:dict(net_arch=[64])"]))


def test_ablation_presets_follow_the_paper(tmp_path):
    tolerance = build_specs(spec_args(tmp_path, preset="tolerance", seeds=[0]))
    assert [spec.params["tolerance"] for spec in tolerance] == [1.0, 0.1, 1e-3, 1e-6]
    assert all(spec.params["tolerance_growth"] == 0.0 and spec.algo == "softcon" for spec in tolerance)
    annealing = build_specs(spec_args(tmp_path, preset="annealing", seeds=[0]))
    grid = [(spec.params["tolerance"], spec.params["tolerance_growth"]) for spec in annealing]
    assert grid == [(d0, eps) for d0 in (1e-3, 1e-6) for eps in (0.0, 2e-3, 1e-3, 1e-6)]
    assert all(spec.params["tolerance_scale"] == "absolute" and spec.algo == "softcon" for spec in annealing)
    assert len({spec.run_id for spec in annealing}) == 8  # every cell its own run folder
    amount = build_specs(spec_args(tmp_path, preset="amount", seeds=[0]))
    sizes = {spec.variant for spec in amount}
    assert sizes == {f"amount={n}" for n in (50, 100, 500, 1000, 2000, 5000)}
    assert {spec.algo for spec in amount} == {"softcon", "pretrain", "pofd"}
    from sb3_softconstraint import Demonstrations

    smallest = next(spec for spec in amount if spec.variant == "amount=50")
    assert len(Demonstrations.load(smallest.params["demos"])) == 50


def test_a_finished_run_is_skipped_and_an_interrupted_one_restarts(tmp_path, monkeypatch):
    spec = RunSpec("softcon", "InvertedDoublePendulum-v5", 0, 1000)
    folder = tmp_path / "runs" / spec.run_id
    folder.mkdir(parents=True)
    (folder / "final_eval.json").write_text(json.dumps({"final_mean": 1.0}))
    monkeypatch.setattr(execution, "run_child", lambda *a, **k: pytest.fail("a finished run was started again"))
    assert execute(spec, tmp_path, 500, 1, 1) == {"final_mean": 1.0}

    interrupted = RunSpec("ppo", "InvertedDoublePendulum-v5", 0, 1000)
    stale = tmp_path / "runs" / interrupted.run_id / "stale.txt"
    stale.parent.mkdir(parents=True)
    stale.write_text("left by a killed run")
    calls = []

    class Done:
        returncode = 1

    monkeypatch.setattr(execution, "run_child", lambda command, **kwargs: calls.append(command) or Done())
    with pytest.raises(RuntimeError, match="failed"):
        execute(interrupted, tmp_path, 500, 1, 1)
    assert not stale.exists() and calls and "--algo" in calls[0] and "ppo" in calls[0]


def test_a_subset_invocation_keeps_the_full_grid_on_record(tmp_path, monkeypatch):
    started = []
    finished = {"final_mean": 0.0, "final_std": 0.0}
    monkeypatch.setattr(grid_worker, "execute", lambda spec, *rest: started.append(spec.run_id) or finished)
    full = ["run", "--seeds", "0", "1", "--out", str(tmp_path)]
    monkeypatch.setattr(sys, "argv", ["benchmark", *full])
    benchmark.run(spec_args(tmp_path))
    subset = ["run", "--seeds", "1", "--algos", "ppo", "--out", str(tmp_path)]
    monkeypatch.setattr(sys, "argv", ["benchmark", *subset])
    benchmark.run(spec_args(tmp_path, seeds=[1], algos=["ppo"]))
    benchmark.run(spec_args(tmp_path, seeds=[1], algos=["ppo"]))  # the same command again adds nothing
    # the subset's run is finished in the grid's database (grid.db), so it is not trained again
    assert len(started) == 7 * 2 and len(set(started)) == 7 * 2
    recorded = json.loads((tmp_path / "specs.json").read_text())
    assert len(recorded) == 7 * 2 and {entry["seed"] for entry in recorded} == {0, 1}
    lines = (tmp_path / "command.txt").read_text().splitlines()
    assert lines == ["sb3-softcon benchmark " + " ".join(full),
                     "sb3-softcon benchmark " + " ".join(subset)]  # fmt: skip


def test_enqueueing_into_a_database_also_records_the_command_in_the_folder(tmp_path, monkeypatch):
    """The database is not committed with the results: the folder must say how its runs were queued."""
    monkeypatch.setattr(grid_worker, "execute", lambda *a: pytest.fail("--workers 0 only enqueues"))
    out, url = tmp_path / "grid", f"sqlite:///{tmp_path / 'queue.db'}"
    argv = ["run", "--seeds", "0", "--storage", url, "--workers", "0", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", ["benchmark", *argv])
    benchmark.run(spec_args(out, seeds=[0], storage=url, workers=0))
    # the folder's record names the paths under the working folder (the test's) relative to it, so the committed
    # results hold no machine's folders; the study keeps the command as given
    recorded = "sb3-softcon benchmark run --seeds 0 --storage sqlite:///queue.db --workers 0 --out grid"
    assert os.getcwd() == str(tmp_path) and (out / "command.txt").read_text().splitlines() == [recorded]
    assert Grid(url, "benchmark").study.user_attrs["commands"] == ["sb3-softcon benchmark " + " ".join(argv)]
    assert len(json.loads((out / "specs.json").read_text())) == 7


def test_recorded_commands_paste_back_into_a_shell(tmp_path, monkeypatch):
    """A --params value with parentheses and brackets (a policy_kwargs dict) is a shell syntax error unquoted."""
    import shlex

    calls = []

    class Done:
        returncode = 0

    monkeypatch.setattr(execution, "run_child", lambda command, **k: calls.append(command) or Done())
    monkeypatch.setattr(execution, "final_evaluation", lambda *a: {"mean": 0.0, "std": 0.0, "returns": [0.0]})
    argv = ["run", "--algos", "ppo", "--seeds", "0", "--params", "policy_kwargs:dict(net_arch=[64, 64])",
            "--variant", "small", "--out", str(tmp_path)]  # fmt: skip
    monkeypatch.setattr(sys, "argv", ["benchmark", *argv])
    benchmark.run(spec_args(tmp_path, algos=["ppo"], seeds=[0], params=[argv[6]], variant="small"))
    (line,) = (tmp_path / "command.txt").read_text().splitlines()
    assert shlex.split(line) == ["sb3-softcon", "benchmark", *argv]
    (run_folder,) = [path for path in (tmp_path / "runs").iterdir() if path.is_dir()]
    assert shlex.split((run_folder / "command.txt").read_text()) == ["python", *calls[0][1:]]


def test_max_runs_and_the_start_window_limit_only_runs_that_would_train(tmp_path, monkeypatch):
    specs = build_specs(spec_args(tmp_path, seeds=[0]))
    done = tmp_path / "runs" / specs[0].run_id / "final_eval.json"  # a finished run: read back, never counted
    done.parent.mkdir(parents=True)
    done.write_text("{}")
    clock = [0.0]
    trained: list[str] = []

    busy = [specs[1]]

    def fake_execute(spec, *rest):
        if spec in busy:  # another invocation has it: its claim is given back, its record read when it is done
            busy.remove(spec)
            (tmp_path / "runs" / spec.run_id).mkdir(parents=True)
            (tmp_path / "runs" / spec.run_id / "final_eval.json").write_text("{}")
            raise RunInProgress("another invocation has it")
        if not (tmp_path / "runs" / spec.run_id / "final_eval.json").exists():
            trained.append(spec.run_id)
            clock[0] += 30 * 60  # each run trains for half an hour
        return {"final_mean": 0.0, "final_std": 0.0}

    monkeypatch.setattr(grid_worker, "execute", fake_execute)
    monkeypatch.setattr(grid_worker.time, "monotonic", lambda: clock[0])
    monkeypatch.setattr(sys, "argv", ["benchmark", "run"])
    benchmark.run(spec_args(tmp_path, seeds=[0], max_runs=2, no_start_after=None))
    assert trained == [specs[2].run_id, specs[3].run_id]

    trained.clear()
    # runs 2 and 3 finished in the grid's database; runs 4, 5, 6 still wait: it starts two, at 0 and 30 min, not 60
    benchmark.run(spec_args(tmp_path, seeds=[0], max_runs=None, no_start_after=50))
    assert trained == [specs[4].run_id, specs[5].run_id]
    benchmark.run(spec_args(tmp_path, seeds=[0], max_runs=0, no_start_after=None))
    assert len(trained) == 2
    with pytest.raises(ValueError, match="--max-runs -1"):
        benchmark.run(spec_args(tmp_path, seeds=[0], max_runs=-1, no_start_after=None))


def test_a_run_queued_again_after_its_worker_died_keeps_its_place_in_the_queue(tmp_path):
    specs = build_specs(spec_args(tmp_path, algos=["ppo"], seeds=[0, 1, 2]))
    grid = Grid(local_storage(tmp_path), create=True, heartbeat_interval=1, grace_period=1)
    grid.enqueue(specs, {"eval_freq": 100, "eval_episodes": 1, "final_episodes": 1})
    numbers = {trial.user_attrs["run_id"]: trial.number for trial in grid.trials()}
    for _death in range(2):  # the first run's worker dies twice; each retry is a new, last-numbered trial
        claimed = grid.claim()
        assert claimed.user_attrs["run_id"] == specs[0].run_id
        time.sleep(2.5)  # its heartbeat goes stale
        grid.retry_stale()
    order = []
    while (trial := grid.claim()) is not None:
        order.append((trial.user_attrs["run_id"], trial.number))
    assert [run_id for run_id, _ in order] == [spec.run_id for spec in specs]  # seed 0 first, not last
    assert order[0][1] > max(numbers.values())  # it was the retry that ran, under its own number
    assert grid.storage.get_trial(grid.trials()[-1]._trial_id).system_attrs["failed_trial"] == numbers[specs[0].run_id]


def test_status_shows_a_dead_workers_run_as_stale_and_leaves_its_speed_out_of_the_estimate(tmp_path):
    specs = build_specs(spec_args(tmp_path, algos=["ppo"], seeds=[0, 1, 2]))  # 1000 steps each
    grid = Grid(local_storage(tmp_path), create=True, heartbeat_interval=1, grace_period=1)
    grid.enqueue(specs, {"eval_freq": 100, "eval_episodes": 1, "final_episodes": 1})
    dead = grid.claim()
    grid.set(dead, "progress", {"steps": 400, "steps_per_s": 50.0})
    time.sleep(2.5)  # its worker stopped beating
    alive = grid.claim()
    grid.set(alive, "progress", {"steps": 200, "steps_per_s": 10.0})
    result = summary(grid)
    assert [entry["stale"] for entry in result["running"]] == [True, False]
    # left: the waiting run's 1000, the dead run's whole 1000 (it trains again from the start), the live one's 800
    assert result["steps_left"] == 2800 and result["steps_per_s"] == 10.0
    text = format_summary(result, "grid")
    assert f"stale {specs[0].run_id}" in text and f"running {specs[1].run_id}" in text
    assert "estimated finish in 5m: 2,800 steps left at 10 steps/s" in text


def test_progress_skips_a_monitor_file_listed_but_gone(tmp_path):
    spec = build_specs(spec_args(tmp_path, algos=["ppo"], seeds=[0]))[0]
    folder = tmp_path / "run"
    monitors = zoo_run_folder(folder, spec)
    monitors.mkdir(parents=True)
    (monitors / "0.monitor.csv").symlink_to(tmp_path / "wiped.csv")  # listed by the glob, gone when read
    (monitors / "1.monitor.csv").write_text('#{"t_start": 0}\nr,l,t\n1.0,30,2.5\n2.0,20,4.0\n')
    assert execution.training_progress(folder, spec) == (50, 4.0)


def test_the_heartbeat_goes_on_while_the_progress_cannot_be_read(tmp_path, monkeypatch):
    from sb3_softconstraint.tools.benchmark import worker

    specs = build_specs(spec_args(tmp_path, algos=["ppo"], seeds=[0]))
    grid = Grid(local_storage(tmp_path), create=True, heartbeat_interval=1, grace_period=1)
    grid.enqueue(specs, {"eval_freq": 100, "eval_episodes": 1, "final_episodes": 1})
    trial = grid.claim()
    beats = []
    monkeypatch.setattr(grid, "heartbeat", beats.append)

    def unreadable(folder, spec):
        raise FileNotFoundError("0.monitor.csv")

    monkeypatch.setattr(worker, "training_progress", unreadable)
    with worker._RunWatch(grid, trial, tmp_path / "run", position=0):
        time.sleep(3.5)
    assert len(beats) >= 3


def test_a_folder_is_live_by_its_lock_not_by_the_pid_it_names(tmp_path, monkeypatch):
    """running.json naming a live process without the run's lock is an interrupted run whose pid was reused."""
    pytest.importorskip("fcntl")
    spec = RunSpec("penalty", "Hopper-v5", 0, 1000)
    folder = tmp_path / "runs" / spec.run_id
    folder.mkdir(parents=True)
    (folder / "progress.txt").write_text("left by a killed invocation")
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])  # the pid's new, unrelated owner
    try:
        (folder / execution.OWNER_FILE).write_text(json.dumps({"pid": other.pid}))
        owners = []

        class Failed:
            returncode = 1

        def fake_run(command, **kwargs):
            owners.append(json.loads((folder / execution.OWNER_FILE).read_text())["pid"])
            return Failed()

        monkeypatch.setattr(execution, "run_child", fake_run)
        with pytest.raises(RuntimeError, match="failed"):
            execute(spec, tmp_path, 500, 1, 1)
        assert not (folder / "progress.txt").exists() and owners == [os.getpid()]
    finally:
        other.kill()
        other.wait()


def test_a_finished_run_records_what_it_ran_under(tmp_path, monkeypatch):
    from importlib import metadata

    class Done:
        returncode = 0

    monkeypatch.setattr(execution, "run_child", lambda *a, **k: Done())
    evaluation = {"mean": 3.0, "std": 1.0, "returns": [2.0, 4.0], "lengths": [5, 5]}
    monkeypatch.setattr(execution, "final_evaluation", lambda *a: evaluation)
    spec = RunSpec("ppo", "Hopper-v5", 1, 1000)
    execute(spec, tmp_path, 500, 1, 2)
    record = json.loads((tmp_path / "runs" / spec.run_id / "final_eval.json").read_text())
    assert record["final_mean"] == 3.0 and record["final_returns"] == [2.0, 4.0] and record["seed"] == 1
    assert record["versions"]["mujoco"] == metadata.version("mujoco")
    assert record["versions"]["stable-baselines3"] == metadata.version("stable-baselines3")


def test_each_run_writes_sb3s_progress_csv_into_its_folder(tmp_path, monkeypatch):
    """The run's SB3_LOGDIR is its folder, where the hyperparameters' ProgressCSV callback writes (the stand-in
    writes there as that callback would)."""
    monkeypatch.setenv(execution.STANDIN_ENV, "0.2")
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    spec = RunSpec("ppo", "Hopper-v5", 0, 1000)
    execute(spec, tmp_path, 500, 1, 1)
    with open(tmp_path / "runs" / spec.run_id / "progress.csv") as file:
        steps = [int(row["time/total_timesteps"]) for row in csv.DictReader(file)]
    assert steps == list(range(100, 1001, 100))


def test_a_run_locked_by_another_process_is_left_alone_and_the_lock_goes_with_the_run(tmp_path, monkeypatch):
    """The claim is a flock, not only a pid file: a holder that has not written running.json yet still wins."""
    pytest.importorskip("fcntl")
    spec = RunSpec("pofd", "Hopper-v5", 2, 1000)
    lock = tmp_path / "runs" / f"{spec.run_id}.lock"
    lock.parent.mkdir(parents=True)
    holder = subprocess.Popen(
        [sys.executable, "-c", f"import fcntl, sys, time; f = open({str(lock)!r}, 'a'); fcntl.flock(f, fcntl.LOCK_EX); "
         "print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        monkeypatch.setattr(execution, "run_child", lambda *a, **k: pytest.fail("started a locked run"))
        with pytest.raises(execution.RunInProgress, match="locked by another invocation"):
            execute(spec, tmp_path, 500, 1, 1)
        assert not (tmp_path / "runs" / spec.run_id).exists()
    finally:
        holder.kill()
        holder.wait()

    # the holder was killed: the kernel released its lock, so the run is ours; the lock file goes when we finish
    seen = []

    class Failed:
        returncode = 1

    def fake_run(command, **kwargs):
        seen.append(lock.exists())
        return Failed()

    monkeypatch.setattr(execution, "run_child", fake_run)
    with pytest.raises(RuntimeError, match="failed"):
        execute(spec, tmp_path, 500, 1, 1)
    assert seen == [True] and not lock.exists()


def test_report_puts_the_paper_beside_ours(tmp_path):
    rng = np.random.default_rng(0)
    for algo in ("softcon", "ppo"):
        for seed in (0, 1, 2) if algo == "softcon" else (0, 2):
            spec = RunSpec(algo, "InvertedDoublePendulum-v5", seed, 1000)
            folder = tmp_path / "runs" / spec.run_id
            run_folder = zoo_run_folder(folder, spec)
            run_folder.mkdir(parents=True)
            final = 1000.0 * (2 if algo == "softcon" else 1) + seed
            record = {**spec.__dict__, "run_id": spec.run_id, "final_mean": final, "final_std": 1.0,
                      "final_episodes": 50, "steps_per_s": 100.0, "train_wall_s": 10.0}  # fmt: skip
            if seed == 2:
                record["versions"] = {"mujoco": "9.9.9", "torch": "0.0"}
            (folder / "final_eval.json").write_text(json.dumps(record))
            # the keys the zoo's EvalCallback writes
            steps, results, lengths = np.array([500, 1000]), rng.normal(size=(2, 3)), np.ones((2, 3))
            np.savez(run_folder / "evaluations.npz", timesteps=steps, results=results, ep_lengths=lengths)
    report(argparse.Namespace(out=str(tmp_path)))
    table = (tmp_path / "table.md").read_text()
    assert "9331.40 +- 5.95" in table and "302.77 +- 37.09" in table  # the paper's Table 1 numbers
    assert f"{np.mean([2000, 2001, 2002]):.2f} +- {np.std([2000, 2001, 2002]):.2f}" in table
    rows = list(csv.DictReader((tmp_path / "runs.csv").open()))
    assert len(rows) == 5
    # the MuJoCo version a run recorded, empty where it recorded none
    assert {(row["seed"], row["mujoco"]) for row in rows} == {("0", ""), ("1", ""), ("2", "9.9.9")}
    # seeds.md: one column per seed, "-" where a method lacks one, best mean first
    seeds = (tmp_path / "seeds.md").read_text().splitlines()
    assert seeds[0] == "### InvertedDoublePendulum-v5, 1,000 steps, default"
    assert seeds[2] == "| method | seed 0 | seed 1 | seed 2 | mean +- std (runs) | IQM [95% CI] | paper Table 1 |"
    ours, ppo = seeds[4].split(" | "), seeds[5].split(" | ")
    assert ours[:5] + ours[6:] == [
        "| Ours (SoftConstraintTRPO)",
        "2000",
        "2001",
        "2002",
        "2001 +- 0.8 (3)",
        "9331.40 +- 5.95 |",
    ]
    assert ppo[:5] + ppo[6:] == ["| PPO", "1000", "-", "1002", "1001 +- 1.0 (2)", "302.77 +- 37.09 |"]
    iqm = json.loads((tmp_path / "iqm.json").read_text())["methods"]
    assert iqm["softcon"]["iqm"] > iqm["ppo"]["iqm"]
    low, high = iqm["softcon"]["ci95"]
    assert low <= iqm["softcon"]["iqm"] <= high
    # seeds.md on one task: the IQM of each method's normalised returns, as iqm.md has it
    assert ours[5] == f"{iqm['softcon']['iqm']:.2f} [{low:.2f}, {high:.2f}]"
    assert (tmp_path / "curves_InvertedDoublePendulum-v5.png").stat().st_size > 1000
    first = (tmp_path / "iqm.json").read_text()
    np.random.seed(12345)  # rliable resamples from numpy's global RNG: the report seeds it, then restores it
    report(argparse.Namespace(out=str(tmp_path)))
    assert (tmp_path / "iqm.json").read_text() == first
    assert np.random.get_state()[1][0] == np.random.RandomState(12345).get_state()[1][0]


def _finished_runs(grid, finals):
    """A finished Hopper-v5 run per value of ``finals[algo]`` (seed = its index), with flat periodic evaluations."""
    for algo, values in finals.items():
        for seed, value in enumerate(values):
            spec = RunSpec(algo, "Hopper-v5", seed, 1000)
            folder = grid / "runs" / spec.run_id
            zoo_run_folder(folder, spec).mkdir(parents=True)
            record = {**_record(algo, "Hopper-v5", seed, value), "final_std": 1.0, "final_episodes": 50,
                      "steps_per_s": 100.0, "train_wall_s": 10.0}  # fmt: skip
            (folder / "final_eval.json").write_text(json.dumps(record))
            np.savez(zoo_run_folder(folder, spec) / "evaluations.npz", timesteps=np.array([500, 1000]),
                     results=np.full((2, 3), float(value)), ep_lengths=np.ones((2, 3)))  # fmt: skip


def test_a_report_over_some_seeds_leaves_the_others_out_and_writes_where_it_is_told(tmp_path):
    finals = {"softcon": [50, 30, 40, -1e4], "ppo": [35, 20, 45, 1e4]}  # seed 3 would turn the order round
    grid, snapshot = tmp_path / "grid", tmp_path / "grid" / "seeds_0-2"
    _finished_runs(grid, finals)
    benchmark_main(["report", "--out", str(grid), "--seeds", "0", "1", "2", "--into", str(snapshot)])
    assert not (grid / "table.md").exists() and not (grid / "runs.csv").exists()  # nothing written beside the runs
    assert {row["seed"] for row in csv.DictReader((snapshot / "runs.csv").open())} == {"0", "1", "2"}
    seeds = (snapshot / "seeds.md").read_text()
    assert "| seed 2 |" in seeds and "seed 3" not in seeds
    ours = finals["softcon"][:3]
    assert f"| 3 | {np.mean(ours):.2f} +- {np.std(ours):.2f} |" in (snapshot / "table.md").read_text()
    improvement = json.loads((snapshot / "improvement.json").read_text())["methods"]["ppo"]["all"]
    assert improvement["probability"] == pytest.approx(pair_count(finals["softcon"][:3], finals["ppo"][:3]))
    assert (snapshot / "curves_Hopper-v5.png").stat().st_size > 1000  # the curves read the runs under --out
    with pytest.raises(SystemExit, match="seeds 0, 1, 2, 3: pass some of those"):
        benchmark_main(["report", "--out", str(grid), "--seeds", "7", "--into", str(snapshot)])


def test_a_rerun_of_some_methods_is_reported_beside_the_kept_runs_of_the_others(tmp_path):
    committed = {"softcon": [10, 20], "pofd": [30, 40]}
    rerun = {"softcon": [70, 90]}
    for name, finals in (("committed", committed), ("rerun", rerun)):
        _finished_runs(tmp_path / name, finals)
    benchmark_main(["report", "--out", str(tmp_path / "rerun"), "--keep-from", str(tmp_path / "committed")])
    finals = {
        (row["algo"], row["seed"]): float(row["final_mean"])
        for row in csv.DictReader((tmp_path / "rerun" / "runs.csv").open())
    }
    assert finals == {("softcon", "0"): 70.0, ("softcon", "1"): 90.0, ("pofd", "0"): 30.0, ("pofd", "1"): 40.0}
    improvement = json.loads((tmp_path / "rerun" / "improvement.json").read_text())["methods"]["pofd"]["all"]
    assert improvement["probability"] == pytest.approx(1.0)
    grids = {row["algo"]: row["grid"] for row in csv.DictReader((tmp_path / "rerun" / "runs.csv").open())}
    assert grids == {"softcon": "", "pofd": str(tmp_path / "committed")}
    # the kept runs' evaluations are read from their own grid
    peaks = json.loads((tmp_path / "rerun" / "peaks.json").read_text())
    assert {(entry["algo"], entry["seed"], entry["best_eval"]) for entry in peaks} == {
        ("softcon", 0, 70.0),
        ("softcon", 1, 90.0),
        ("pofd", 0, 30.0),
        ("pofd", 1, 40.0),
    }
    with pytest.raises(SystemExit, match="no finished run there of a method other than softcon"):
        benchmark_main(["report", "--out", str(tmp_path / "rerun"), "--keep-from", str(tmp_path / "rerun")])


def test_readme_blocks_are_refilled_from_seeds_md(tmp_path):
    results = tmp_path / "results" / "pilot"
    results.mkdir(parents=True)
    (results / "seeds.md").write_text(
        "### A, 1 steps, default\n\n| m | s0 |\n|---|---|\n| x | 1 |\n\n### B, 2 steps, default\n\n| y |\n"
    )
    block = "<!-- seeds: results/pilot/seeds.md :: A, 1 steps, default -->\n{}<!-- /seeds -->"
    text = "intro\n" + block.format("| stale | 0 |\n") + "\noutro\n"
    synced = reporting.sync_tables(text, tmp_path)
    assert synced == "intro\n" + block.format("| m | s0 |\n|---|---|\n| x | 1 |\n") + "\noutro\n"
    assert reporting.sync_tables(synced, tmp_path) == synced
    with pytest.raises(KeyError, match="no section 'C, 3 steps, default'.*A, 1 steps, default, B, 2 steps, default"):
        reporting.sync_tables(text.replace("A, 1 steps", "C, 3 steps"), tmp_path)
    with pytest.raises(FileNotFoundError, match="benchmark report --out"):
        reporting.sync_tables(text.replace("results/pilot", "results/none"), tmp_path)
    readme = tmp_path / "README.md"
    readme.write_text(text)
    with pytest.raises(SystemExit, match="differ from the seeds.md"):
        benchmark_main(["tables", str(readme), "--check"])
    benchmark_main(["tables", str(readme)])
    assert readme.read_text() == synced
    benchmark_main(["tables", str(readme), "--check"])


def test_summary_rows_are_refilled_from_the_method_with_their_paper_value(tmp_path):
    results = tmp_path / "results"
    (results / "grid").mkdir(parents=True)
    # seed 3 of ours arrived: its mean and IQM changed and it now ranks above Pre-train
    (results / "grid" / "seeds.md").write_text(
        "### Hopper-v5, 1,000,000 steps, default\n\n| method | seed 0 | mean +- std (runs) | IQM [95% CI] | paper Table 1 |\n"
        "|---|---|---|---|---|\n| Ours | 9 | 9.0 +- 1.0 (4) | 1.10 [1.00, 1.20] | 2329.89 +- 125.85 |\n"
        "| Pre-train | 8 | 8.0 +- 0.0 (3) | 1.00 [1.00, 1.00] | 1356.47 +- 470.43 |\n"
        "| TRPO | 1 | 1.0 +- 0.0 (3) | 0.0 [0.0, 0.0] | - |\n"
    )  # fmt: skip
    stale = "| Hopper-v5 | 1M | 7.0 +- 1.0 (3) | 0.90 [0.80, 1.00] | 2 of 3 | 2329.89 +- 125.85 | `results/grid` |"
    text = f"intro\n\n| task | steps | mean | IQM | rank | paper | results |\n|---|---|---|---|---|---|---|\n{stale}\n"
    synced = reporting.sync_summary_rows(text, results)
    row = "| Hopper-v5 | 1M | 9.0 +- 1.0 (4) | 1.10 [1.00, 1.20] | 1 of 3 | 2329.89 +- 125.85 | `results/grid` |"
    assert synced == text.replace(stale, row)
    assert reporting.sync_summary_rows(synced, results) == synced
    # a paper value no method has (or TRPO's "-", shared by no method of the paper) names no method
    with pytest.raises(KeyError, match="paper value '1.00'"):
        reporting.sync_summary_rows(text.replace("2329.89 +- 125.85", "1.00"), results)
    with pytest.raises(KeyError, match="paper value '-'"):
        reporting.sync_summary_rows(text.replace("2329.89 +- 125.85", "-"), results)


def _record(algo, env, seed, final, variant="default", budget=1000):
    spec = RunSpec(algo, env, seed, budget, variant)
    return {**spec.__dict__, "run_id": spec.run_id, "final_mean": float(final)}


def test_probability_of_improvement_is_the_share_of_winning_pairs(tmp_path):
    finals = {
        ("softcon", "Hopper-v5"): [30, 10, 50],
        ("softcon", "Walker2d-v5"): [5, 6, 7],
        ("pofd", "Hopper-v5"): [20, 20, 40, 10],  # four runs, one tie with ours
        ("pofd", "Walker2d-v5"): [1, 2, 3],
        ("ppo", "Hopper-v5"): [60, 70],  # above ours on its only task
    }
    records = [_record(algo, env, seed, value) for (algo, env), values in finals.items() for seed, value in enumerate(values)]
    records.append(_record("pofd", "Hopper-v5", 0, 1e6, variant="other"))  # another variant takes no part
    reporting.write_improvement(records, tmp_path)
    result = json.loads((tmp_path / "improvement.json").read_text())["methods"]
    for algo in ("pofd", "ppo"):
        for task, entry in result[algo]["tasks"].items():
            env = task.split("/")[0]
            assert entry["probability"] == pytest.approx(pair_count(finals["softcon", env], finals[algo, env]))
            assert 0.0 <= entry["ci95"][0] <= entry["probability"] <= entry["ci95"][1] <= 1.0
    assert set(result["pofd"]["tasks"]) == {"Hopper-v5/1000", "Walker2d-v5/1000"} and set(result["ppo"]["tasks"]) == {
        "Hopper-v5/1000"
    }
    assert result["pofd"]["tasks"]["Walker2d-v5/1000"]["probability"] == 1.0 and result["ppo"]["all"]["probability"] == 0.0
    # over both tasks: the first three runs of each on each task, the per-task probabilities averaged
    pofd_first = {env: finals["pofd", env][:3] for env in ("Hopper-v5", "Walker2d-v5")}
    expected = np.mean([pair_count(finals["softcon", env], pofd_first[env]) for env in pofd_first])
    assert result["pofd"]["all"]["probability"] == pytest.approx(expected) and result["pofd"]["all"]["runs"] == [3, 3]
    table = (tmp_path / "improvement.md").read_text()
    assert "| PPO | " in table and "| POfD | " in table
    first = (tmp_path / "improvement.json").read_text()
    np.random.seed(7)
    reporting.write_improvement(records, tmp_path)
    assert (tmp_path / "improvement.json").read_text() == first  # the bootstrap is seeded whatever numpy's state
    (tmp_path / "improvement.json").unlink()
    reporting.write_improvement([r for r in records if r["algo"] != "softcon"], tmp_path)
    assert not (tmp_path / "improvement.json").exists()  # without ours there is nothing to report


def test_kendall_tau_matches_scipy_on_orders_without_ties():
    from scipy.stats import kendalltau

    rng = np.random.default_rng(3)
    for n in (2, 3, 7):
        for _ in range(20):
            first, second = rng.permutation(n).tolist(), rng.normal(size=n).tolist()
            assert reporting.kendall_tau(first, second) == pytest.approx(kendalltau(first, second).statistic)
    assert reporting.kendall_tau([1, 2, 3], [10, 20, 30]) == 1.0 and reporting.kendall_tau([1, 2, 3], [3, 2, 1]) == -1.0


def test_order_sets_the_methods_by_mean_beside_the_papers_order(tmp_path):
    finals = {  # Hopper-v5 in the paper: ours 2330 > Pre-train 1356 > MMD-IL 119 > PPO 17
        "softcon": [100, 300],
        "pretrain": [900, 1100],
        "mmd_il": [500],
        "ppo": [0, 10],
        "trpo": [2000, 2000],
    }
    records = [_record(algo, "Hopper-v5", seed, value) for algo, values in finals.items() for seed, value in enumerate(values)]
    records.append(_record("softcon", "Hopper-v5", 0, 1e6, variant="other"))  # another variant takes no part
    records.append(_record("ppo", "Walker2d-v5", 0, 5.0))  # a task with one method has no order
    reporting.write_order(records, tmp_path)
    (entry,) = json.loads((tmp_path / "order.json").read_text())
    assert entry["here"] == ["pretrain", "mmd_il", "softcon", "ppo"]  # TRPO is not in Table 1: left out
    assert entry["paper"] == ["softcon", "pretrain", "mmd_il", "ppo"]
    assert entry["ours_rank"] == [3, 1] and entry["runs"] == [1, 2]
    # pairs: of the 6, ours against each of the 2 above it here are discordant, the other 4 concordant
    assert entry["kendall_tau"] == pytest.approx((4 - 2) / 6)
    table = (tmp_path / "order.md").read_text()
    row = "| Hopper-v5 | 1,000 | 1-2 | Pre-train > MMD-IL > Ours > PPO | Ours > Pre-train > MMD-IL > PPO | 3 / 1 of 4 | 0.33 |"
    assert row in table


def test_diagnostics_count_what_each_update_of_ours_did(tmp_path):
    from stable_baselines3.common.logger import HumanOutputFormat, Logger

    cases = ["trpo", "trpo", "constrained", "recovery", "no_reward", "constrained", "trpo"]
    nus = [0.0, 0.0, 1.5, float("nan"), float("nan"), 0.0, 0.0]
    mmd = [0.5, 0.3, 0.2, 0.25, 0.1, 0.08, 0.06]
    ours = _record("softcon", "Hopper-v5", 1, 1234.4)
    folder = tmp_path / "runs" / ours["run_id"]
    folder.mkdir(parents=True)
    with open(folder / "train.log", "w") as stream:
        logger = Logger(str(folder), [HumanOutputFormat(stream)])
        for update, (case, nu, value) in enumerate(zip(cases, nus, mmd, strict=True), start=1):
            logger.record("time/total_timesteps", 1024 * update)
            logger.record("train/mmd2", value)
            logger.record("train/tolerance", 0.1 - 0.01 * update)
            logger.record("train/step_case", case, exclude="tensorboard")
            if nu == nu:  # the dual is not solved on recovery steps: nu is not logged
                logger.record("train/lagrange_nu", nu)
            logger.dump(1024 * update)
        logger.close()
    others = [
        _record("softcon", "Hopper-v5", 0, 900.0),  # no train.log: left out
        _record("pretrain", "Hopper-v5", 1, 1000.0),  # not ours
        _record("softcon", "Hopper-v5", 1, 5.0, variant="other"),  # not the default variant
    ]
    reporting.write_diagnostics([*others, ours], tmp_path)
    (entry,) = json.loads((tmp_path / "diagnostics.json").read_text())
    assert (entry["env"], entry["seed"], entry["updates"]) == ("Hopper-v5", 1, len(cases))
    assert entry["step_cases"] == {case: cases.count(case) for case in set(cases)}
    logged_nu = [nu for nu in nus if nu == nu]
    assert entry["constraint_active_fraction"] == pytest.approx(sum(nu > 0 for nu in logged_nu) / len(logged_nu))
    assert entry["first_mmd2"] == pytest.approx(0.5) and entry["last_mmd2"] == pytest.approx(0.06)
    assert entry["last_tolerance"] == pytest.approx(0.1 - 0.01 * len(cases))
    row = "| Hopper-v5 | 1,000 | 1 | 1234 | 7 | 3 | 2 | 1 | 1 | 20% | 0.5 / 0.06 | 0.03 |"
    assert row in (tmp_path / "diagnostics.md").read_text()
    # no run of ours with a log: nothing is written
    reporting.write_diagnostics(others, tmp_path / "none")
    assert not (tmp_path / "none").exists()


def test_peaks_set_each_runs_best_evaluation_beside_its_final_return(tmp_path):
    rng = np.random.default_rng(1)
    curves = {("pofd", 0): [10.0, 900.0, 300.0], ("pofd", 1): [50.0, 60.0, 700.0], ("mmd_il", 0): [5.0, 6.0, 7.0]}
    lengths = {("pofd", 0): [20, 400, 30], ("pofd", 1): [25, 35, 1000], ("mmd_il", 0): [8, 9, 6]}
    records, steps = [], np.array([100, 200, 300])
    for (algo, seed), curve in curves.items():
        record = _record(algo, "Hopper-v5", seed, curve[-1] - 1.0)
        spec = RunSpec(algo, "Hopper-v5", seed, 1000)
        folder = zoo_run_folder(tmp_path / "runs" / spec.run_id, spec)
        folder.mkdir(parents=True)
        noise = rng.normal(size=(3, 4))  # per-episode returns whose means are the curve
        results = np.array(curve)[:, None] + noise - noise.mean(axis=1, keepdims=True)
        episode_lengths = np.repeat(np.array(lengths[algo, seed])[:, None], 4, axis=1)
        episode_lengths[:, 0] += 2  # per-episode lengths whose means are the length plus 0.5
        np.savez(folder / "evaluations.npz", timesteps=steps, results=results, ep_lengths=episode_lengths)
        records.append(record)
    records.append(_record("ppo", "Hopper-v5", 0, 3.0))  # no evaluations.npz: left out
    reporting.write_peaks(records, tmp_path)
    entries = {(e["algo"], e["seed"]): e for e in json.loads((tmp_path / "peaks.json").read_text())}
    assert set(entries) == set(curves)
    for key, curve in curves.items():
        best = int(np.argmax(curve))
        assert entries[key]["best_eval"] == pytest.approx(curve[best]) and entries[key]["best_step"] == steps[best]
        assert entries[key]["eval_episodes"] == 4
        assert entries[key]["best_length"] == pytest.approx(lengths[key][best] + 0.5)
        assert entries[key]["last_length"] == pytest.approx(lengths[key][-1] + 0.5)
    table = (tmp_path / "peaks.md").read_text()
    # POfD's lengths at its runs' best evaluations: 400.5 and 1000.5; at their last: 30.5 and 1000.5
    assert "| Hopper-v5 | 1,000 | POfD | 800 (2) | 499 | s0: 900 (0k), s1: 700 (0k) | 700 / 516 |" in table
    assert table.index("| POfD |") < table.index("| MMD-IL |")  # ordered by the best evaluation


def test_distance_averages_each_runs_last_tenth_of_mmd2_and_orders_the_methods_by_it(tmp_path):
    from stable_baselines3.common.logger import HumanOutputFormat, Logger

    rng = np.random.default_rng(2)

    def logged(low: int, high: int, scale: float, count: int) -> list[float]:
        return list(rng.integers(low, high, count) * scale)  # three significant digits: the stdout log keeps them all

    series = {("penalty", 0): logged(100, 500, 1e-3, 25), ("penalty", 1): logged(100, 500, 1e-3, 25),
              ("softcon", 0): logged(500, 999, 1e-3, 9), ("mmd_il", 3): logged(100, 999, 1e-5, 40)}  # fmt: skip
    records = []
    for (algo, seed), values in series.items():
        record = _record(algo, "Hopper-v5", seed, 100.0 * (seed + 1))
        folder = tmp_path / "runs" / record["run_id"]
        folder.mkdir(parents=True)
        with open(folder / "train.log", "w") as stream:
            logger = Logger(str(folder), [HumanOutputFormat(stream)])
            for update, value in enumerate(values, start=1):
                logger.record("time/total_timesteps", 1024 * update)
                logger.record("train/mmd2", float(value))
                logger.record("train/kernel_bandwidth", 2.5)
                logger.dump(1024 * update)
                logger.record("eval/mean_reward", 1.0)  # an evaluation dump between updates carries no update
                logger.dump(1024 * update)
            logger.close()
        records.append(record)
    others = [_record("pofd", "Hopper-v5", 0, 7.0), _record("softcon", "Hopper-v5", 1, 5.0, variant="other")]
    reporting.write_distance([*records, *others], tmp_path)
    entries = {(e["algo"], e["seed"]): e for e in json.loads((tmp_path / "distance.json").read_text())}
    assert set(entries) == set(series)  # no train.log, or not the default variant: left out
    for key, values in series.items():
        tenth = max(1, len(values) // 10)  # 2, 2, 1 and 4 updates
        assert entries[key]["last_updates"] == tenth
        assert entries[key]["last_mmd2"] == pytest.approx(sum(values[-tenth:]) / tenth)
        assert entries[key]["kernel_bandwidth"] == [2.5]
    table = (tmp_path / "distance.md").read_text()
    penalty = (entries["penalty", 0]["last_mmd2"] + entries["penalty", 1]["last_mmd2"]) / 2
    assert f"| Hopper-v5 | 1,000 | Penalty | {penalty:.3g} (2) | 150 |" in table
    assert table.index("| MMD-IL |") < table.index("| Penalty |") < table.index("| Ours (SoftConstraintTRPO) |")
    reporting.write_distance(others, tmp_path / "none")
    assert not (tmp_path / "none").exists()


def test_compare_pairs_each_variant_with_the_reference_run_of_the_same_seed(tmp_path, capsys):
    reference_values = {0: 100.0, 1: 200.0, 2: 300.0}
    variant_values = {0: 150.0, 2: 250.0, 5: 999.0}  # seed 1 missing, seed 5 has no reference
    for folder, variant, values in (("ref", "default", reference_values), ("new", "tight", variant_values)):
        for seed, value in values.items():
            record = _record("softcon", "Hopper-v5", seed, value, variant)
            path = tmp_path / folder / "runs" / record["run_id"] / "final_eval.json"
            path.parent.mkdir(parents=True)
            path.write_text(json.dumps(record))
    benchmark_main(["compare", "--out", str(tmp_path / "new"), "--reference", str(tmp_path / "ref")])
    rows = [line for line in (tmp_path / "new" / "paired.md").read_text().splitlines() if line.startswith("| Hopper-v5")]
    assert len(rows) == 1
    cells = [cell.strip() for cell in rows[0].strip("|").split("|")]
    differences = np.array([150.0 - 100.0, 250.0 - 300.0])
    assert cells[3:5] == ["tight", "2"]
    assert cells[7] == f"{differences.mean():.1f} +- {differences.std():.1f}" and cells[8] == "1 of 2"
    assert cells[9] == "s0: 50.0, s2: -50.0"
    # --output names the table; without --reference a folder's own default runs are the reference, and its
    # default runs are not paired with themselves
    benchmark_main(["compare", "--out", str(tmp_path / "new"), "--reference", str(tmp_path / "ref"), "--output", "x.md"])
    assert (tmp_path / "new" / "x.md").read_text() == (tmp_path / "new" / "paired.md").read_text()
    with pytest.raises(SystemExit, match="no run under"):
        benchmark_main(["compare", "--out", str(tmp_path / "ref")])
    with pytest.raises(SystemExit, match="--reference-variant"):
        benchmark_main(["compare", "--out", str(tmp_path / "new"), "--reference", str(tmp_path / "ref"),
                        "--reference-variant", "missing"])  # fmt: skip


def test_components_sum_to_the_monitors_dense_return_and_runs_without_a_model_are_kept(tmp_path):
    from stable_baselines3 import PPO

    from sb3_softconstraint.envs import make_sparse_vec_env
    from sb3_softconstraint.tools.benchmark.components import _summary, episode_components

    env = make_sparse_vec_env("Hopper-v5", n_envs=1, seed=3)
    model = PPO("MlpPolicy", env, n_steps=64, seed=0)
    episodes = episode_components(model, env, 3)
    assert len(episodes) == 3
    for episode in episodes:
        # the Monitor sums the rewards the task returned; the terms come from info, a separate record of them
        assert set(episode["terms"]) == {"reward_forward", "reward_ctrl", "reward_survive"}
        assert sum(episode["terms"].values()) == pytest.approx(episode["dense_return"], rel=1e-4, abs=1e-4)
        assert 0 < episode["length"] < 1000 and episode["terminated"]  # an untrained hopper falls
    # InvertedDoublePendulum-v5 names two of its three terms "..._penalty": all three are summed
    pendulum = make_sparse_vec_env("InvertedDoublePendulum-v5", n_envs=1, seed=3)
    for episode in episode_components(PPO("MlpPolicy", pendulum, n_steps=64, seed=0), pendulum, 2):
        assert set(episode["terms"]) == {"reward_survive", "distance_penalty", "velocity_penalty"}
        assert sum(episode["terms"].values()) == pytest.approx(episode["dense_return"], rel=1e-4, abs=1e-4)
    pendulum_model = PPO("MlpPolicy", pendulum, n_steps=64, seed=0)
    assert _summary(episode_components(pendulum_model, pendulum, 1))["terms_sum_to_return"]

    # a task that reports no terms: the summary says its terms do not make up the return (full throttle costs
    # 0.1 per step, so the return is -99.9 over the 999 steps)
    class FullThrottle:
        def predict(self, obs, deterministic=True):
            return np.ones((1, 1), dtype=np.float32), None

    car = make_sparse_vec_env("MountainCarContinuous-v0", n_envs=1, seed=3)
    car_episodes = episode_components(FullThrottle(), car, 1)
    assert car_episodes[0]["terms"] == {} and car_episodes[0]["dense_return"] == pytest.approx(-99.9, abs=0.01)
    assert not _summary(car_episodes)["terms_sum_to_return"]
    # a grid with a model for one finished run and none for the other: the second is skipped, an earlier
    # measurement of it is kept
    out = tmp_path / "grid"
    with_model, without_model = RunSpec("ppo", "Hopper-v5", 0, 64), RunSpec("ppo", "Hopper-v5", 1, 64)
    for spec in (with_model, without_model):
        folder = out / "runs" / spec.run_id
        folder.mkdir(parents=True)
        record = {"algo": spec.algo, "env": spec.env, "seed": spec.seed, "budget": spec.budget, "variant": "default",
                  "run_id": spec.run_id, "final_mean": 0.0}  # fmt: skip
        (folder / "final_eval.json").write_text(json.dumps(record))
    zoo = zoo_run_folder(out / "runs" / with_model.run_id, with_model)
    zoo.mkdir(parents=True)
    model.save(zoo / "Hopper-v5.zip")
    # the final evaluation's returns, from SB3's evaluate_policy on the saved model: the replay must repeat them
    final_returns = final_evaluation(with_model, zoo, 3)["returns"]
    marker = out / "runs" / with_model.run_id / "final_eval.json"
    marker.write_text(json.dumps({**json.loads(marker.read_text()), "final_returns": final_returns}))
    earlier = {"algo": "ppo", "env": "Hopper-v5", "seed": 1, "budget": 64, "variant": "default", "episodes": 2,
               "dense_return": 5.0, "terms": {"reward_forward": 5.0}, "length": 9.0, "terminated": 1.0,
               "x_position": 0.1}  # fmt: skip
    (out / "components.json").write_text(json.dumps({without_model.run_id: earlier}))
    benchmark_main(["components", "--out", str(out), "--episodes", "2"])
    measured = json.loads((out / "components.json").read_text())
    assert measured[without_model.run_id] == earlier
    assert measured[with_model.run_id]["episodes"] == 2
    assert measured[with_model.run_id]["replays_final_eval"] is True
    table = (out / "components.md").read_text()
    assert "### Hopper-v5, 64 steps" in table and "| PPO | 2 | " in table
    assert "equal the final evaluation's first ones in 1 of 1 runs" in table
    # a final evaluation the replay does not repeat (as on another CPU) is recorded as such
    marker.write_text(json.dumps({**json.loads(marker.read_text()), "final_returns": [r + 1.0 for r in final_returns]}))
    (out / "components.json").write_text(json.dumps({without_model.run_id: earlier}))
    benchmark_main(["components", "--out", str(out), "--episodes", "2"])
    assert json.loads((out / "components.json").read_text())[with_model.run_id]["replays_final_eval"] is False


def test_components_table_says_in_how_many_runs_the_terms_miss_part_of_the_return(tmp_path):
    from sb3_softconstraint.tools.benchmark.components import write_components_table

    def entry(seed, terms, dense_return):
        return {"algo": "ppo", "env": "MountainCarContinuous-v0", "seed": seed, "budget": 100, "variant": "default",
                "episodes": 1, "dense_return": dense_return, "terms": terms, "length": 999.0, "terminated": 0.0,
                "x_position": None, "replays_final_eval": True,
                "terms_sum_to_return": bool(np.isclose(sum(terms.values()), dense_return))}  # fmt: skip

    # seed 0's one term is its whole return, seed 1 reports none of its -99.9
    measured = {"a": entry(0, {"reward_goal": 90.0}, 90.0), "b": entry(1, {}, -99.9)}
    write_components_table(measured, tmp_path)
    table = (tmp_path / "components.md").read_text()
    assert "The terms do not sum to the return in 1 of 2 runs" in table
    assert "| PPO | 2 | -5.0 | 45.0 | 0% | 999 | - |" in table  # (90 - 99.9) / 2, the goal term (90 + 0) / 2
    write_components_table({"a": measured["a"]}, tmp_path)
    assert "do not sum" not in (tmp_path / "components.md").read_text()


def test_compare_ranks_configurations_by_normalised_score_and_reads_their_hold_from_the_logs(tmp_path):
    from stable_baselines3.common.logger import CSVOutputFormat, HumanOutputFormat, Logger

    # the normalisation read here straight from the shipped files, not through the reporting code
    calibration = json.loads(shipped.data_dir("demos").joinpath("calibration.json").read_text())
    envs = ("HalfCheetah-v5", "Hopper-v5")
    randoms = {env: calibration[env]["random_policy"]["dense_mean"] for env in envs}
    demos = {env: json.loads(shipped.data_dir("demos").joinpath(env, "manifest.json").read_text())["imperfect"]["mean_return"]
             for env in envs}  # fmt: skip

    def score(algo: str, variant: str, seed: int) -> float:
        returns = dict(zip(envs, finals[algo, variant, seed], strict=True))
        return sum((returns[env] - randoms[env]) / (demos[env] - randoms[env]) for env in envs) / len(envs)

    finals = {  # (algo, variant, seed): (HalfCheetah-v5, Hopper-v5)
        ("softcon", "default", 0): (1000.0, 500.0), ("softcon", "default", 1): (2000.0, 800.0),
        ("softcon", "fast", 0): (3000.0, 900.0), ("softcon", "fast", 1): (1500.0, 700.0),
        ("softcon", "slow", 0): (500.0, 3000.0),  # one seed, a higher score than fast's two: ranked below them
        ("softcon", "half", 0): (4000.0, None),  # one task only: not scored
        ("penalty_ann", "default", 0): (100.0, 100.0), ("penalty_ann", "quick", 0): (200.0, 300.0),
    }  # fmt: skip
    # per update: step case, recovery, nu; bound: the recovery step or nu > 0 (updates 2, 5 and 6), not case 3's nu = 0
    updates = [("trpo", 0, "nan"), ("constrained", 0, 0.4), ("constrained", 0, 0.0), ("trpo", 0, "nan"),
               ("recovery", 1, "nan"), ("no_reward", 1, "nan"), ("trpo", 0, "nan"), ("constrained", 0, 0.0)]  # fmt: skip
    for (algo, variant, seed), values in finals.items():
        folder = tmp_path / ("ref" if variant == "default" else "new")
        for env, value in zip(envs, values, strict=True):
            if value is None:
                continue
            record = _record(algo, env, seed, value, variant) | {"train_wall_s": 1800.0}
            run = folder / "runs" / record["run_id"]
            run.mkdir(parents=True)
            (run / "final_eval.json").write_text(json.dumps(record))
            # the reference's logs are stdout logs (train.log), the variants' SB3 CSV
            human = variant == "default"
            output = HumanOutputFormat(str(run / "train.log")) if human else CSVOutputFormat(str(run / "progress.csv"))
            logger = Logger(str(run), [output])
            for update, (case, recovery, nu) in enumerate(updates, start=1):
                logger.record("time/total_timesteps", 1024 * update)
                logger.record("train/mmd2", 0.01 * update + seed)
                logger.record("train/step_case", case)
                if algo == "softcon":
                    logger.record("train/tolerance", 0.05 * update)
                    logger.record("train/recovery", recovery)
                    logger.record("train/lagrange_nu", float(nu))
                else:
                    logger.record("train/penalty_coef", 2.0 * 0.5**update)
                logger.dump(1024 * update)
            logger.close()
    benchmark_main(["compare", "--out", str(tmp_path / "new"), "--reference", str(tmp_path / "ref")])
    ranked = json.loads((tmp_path / "new" / "ranking.json").read_text())
    assert ranked["tasks"] == list(envs)
    assert ranked["cpu_hours"] == pytest.approx(9 * 0.5)  # the 9 runs of the grid, not the reference's
    assert "trained for 4.5 CPU hours" in (tmp_path / "new" / "ranking.md").read_text()
    rows = ranked["rows"]
    assert [(row["algo"], row["variant"], row["seeds"]) for row in rows] == [
        ("penalty_ann", "quick", [0]),
        ("softcon", "fast", [0, 1]),
        ("softcon", "slow", [0]),
    ]  # "half" lacks a task
    assert score("softcon", "slow", 0) > np.mean([score("softcon", "fast", seed) for seed in (0, 1)])
    fast, slow = rows[1], rows[2]
    assert fast["scores"] == pytest.approx([score("softcon", "fast", 0), score("softcon", "fast", 1)])
    default = [score("softcon", "default", seed) for seed in (0, 1)]
    assert fast["difference"] == pytest.approx(np.mean(fast["scores"]) - np.mean(default))
    assert slow["difference"] == pytest.approx(score("softcon", "slow", 0) - default[0])  # the default's seed 0 alone
    assert "| Ours (SoftConstraintTRPO) | 1,000 | slow | 1 |" in (tmp_path / "new" / "ranking.md").read_text()
    # --envs scores on the named tasks only: "half" now appears; --seeds keeps only those seeds, --into writes elsewhere
    benchmark_main(["compare", "--out", str(tmp_path / "new"), "--reference", str(tmp_path / "ref"),
                    "--envs", "HalfCheetah-v5", "--seeds", "0", "--into", str(tmp_path / "s0")])  # fmt: skip
    only = json.loads((tmp_path / "s0" / "ranking.json").read_text())["rows"]
    assert [row["variant"] for row in only if row["algo"] == "softcon"] == ["half", "fast", "slow"]
    assert not (tmp_path / "s0" / "runs").exists()
    # the hold: 3 of 8 updates bound, the last at update 6; d_k and MMD^2 at the last update; lambda left 0.5^7
    entries = {(e["env"], e["algo"], e["variant"]): e for e in json.loads((tmp_path / "new" / "mechanisms.json").read_text())}
    hopper = entries["Hopper-v5", "softcon", "fast"]
    assert hopper["seeds"] == [0, 1]
    assert hopper["means"]["bound_share"] == pytest.approx(3 / 8)
    assert hopper["means"]["last_bound_update"] == 6
    assert hopper["means"]["last_tolerance"] == pytest.approx(0.4)
    assert hopper["means"]["last_mmd2"] == pytest.approx(0.08 + 0.5)
    # the reference's, read from its stdout logs
    assert hopper["reference_means"]["final_mean"] == pytest.approx((500.0 + 800.0) / 2)
    assert hopper["reference_means"]["bound_share"] == pytest.approx(3 / 8)
    quick = entries["Hopper-v5", "penalty_ann", "quick"]["means"]
    assert quick["bound_share"] is None and quick["last_tolerance"] is None
    assert quick["penalty_left"] == pytest.approx(0.5**7)
    assert ("HalfCheetah-v5", "softcon", "half") in entries  # the hold needs no second task
    table = (tmp_path / "new" / "mechanisms.md").read_text()
    assert "| Hopper-v5 | 1,000 | Ours (SoftConstraintTRPO) | fast | 2 | 800 | 38% | 6 | 0.4 | - | 0.58 |" in table
    assert "| Hopper-v5 | 1,000 | Penalty + Ann. | quick | 1 | 300 | - | - | - | 0.0078 | 0.08 |" in table
    # the reference row once per task, method and seeds: fast (seeds 0, 1) and slow (seed 0) on Hopper-v5
    assert table.count("| Hopper-v5 | 1,000 | Ours (SoftConstraintTRPO) | default (reference) |") == 2
    # without --reference, or naming --out itself, a grid's own default runs are the reference, and never ranked
    import shutil

    for folder in ("new", "ref"):
        shutil.copytree(tmp_path / folder / "runs", tmp_path / "mixed" / "runs", dirs_exist_ok=True)
    for name, reference in (("own", []), ("named", ["--reference", str(tmp_path / "mixed")])):
        benchmark_main(["compare", "--out", str(tmp_path / "mixed"), *reference, "--into", str(tmp_path / name)])
        assert json.loads((tmp_path / name / "ranking.json").read_text())["rows"] == rows
        assert (tmp_path / name / "mechanisms.md").read_text() == table
