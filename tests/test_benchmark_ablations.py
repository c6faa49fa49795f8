"""The ablations report (``ablations.md`` / ``.json``): the presets' runs recognised, and every figure it states
recomputed here from the synthetic runs by brute force."""

import argparse
import json
from itertools import product

import numpy as np
import pytest
from helpers import pair_count

from sb3_softconstraint import Demonstrations
from sb3_softconstraint.tools.benchmark.ablations import preset_setting, write_ablations
from sb3_softconstraint.tools.benchmark.report import report
from sb3_softconstraint.tools.benchmark.run import build_specs
from sb3_softconstraint.tools.benchmark.spec import RunSpec, zoo_run_folder


def _record(algo, seed, final, variant, env="HalfCheetah-v5", budget=1000):
    spec = RunSpec(algo, env, seed, budget, variant)
    return {**spec.__dict__, "run_id": spec.run_id, "final_mean": float(final)}


def _write_log(folder, cases, mmd2):
    """A ``train.log`` as SoftConstraintTRPO's stdout logger writes it, one table per update."""
    from stable_baselines3.common.logger import HumanOutputFormat, Logger

    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "train.log", "w") as stream:
        logger = Logger(str(folder), [HumanOutputFormat(stream)])
        for update, (case, value) in enumerate(zip(cases, mmd2, strict=True), start=1):
            logger.record("train/mmd2", value)
            logger.record("train/step_case", case, exclude="tensorboard")
            logger.dump(1024 * update)
        logger.close()


def test_every_presets_variant_is_read_back_as_its_setting(tmp_path):
    def args(preset):
        return argparse.Namespace(preset=preset, envs=["HalfCheetah-v5"], seeds=[0], budget=1000, out=str(tmp_path))

    for spec in build_specs(args("tolerance")):
        assert preset_setting(spec.variant) == ("tolerance", (spec.params["tolerance"],))
    for spec in build_specs(args("annealing")):
        assert preset_setting(spec.variant) == ("annealing", (spec.params["tolerance"], spec.params["tolerance_growth"]))
    for spec in build_specs(args("amount")):
        preset, (pairs,) = preset_setting(spec.variant)
        assert preset == "amount" and len(Demonstrations.load(spec.params["demos"])) == pairs
    shares = {preset_setting(spec.variant) for spec in build_specs(args("quality"))}
    assert shares == {("quality", (share,)) for share in (0.0, 0.25, 0.5, 0.75, 1.0)}
    for variant in ("default", "pofd_lambda=0.1", "d0=abc", "amount=5,x=1"):
        assert preset_setting(variant) is None


def test_amount_rows_are_the_seeds_means_and_ours_against_each_baseline_is_the_share_of_winning_pairs(tmp_path):
    finals = {  # (algo, pairs): one final return per seed
        ("softcon", 50): [100, 300, 200],
        ("pofd", 50): [150, 150, 400],
        ("pretrain", 50): [10, 20, 30],
        ("softcon", 1000): [900, 800, 700],
        ("pofd", 1000): [800, 100],  # a seed not finished
        ("pretrain", 1000): [950, 990, 1],
        ("softcon", 5000): [50, 60, 70],
        ("pretrain", 5000): [40, 80, 70],  # POfD has not run here: the pair leaves this setting out
    }
    records = [_record(algo, seed, value, f"amount={pairs}") for (algo, pairs), values in finals.items()
               for seed, value in enumerate(values)]  # fmt: skip
    records.append(_record("softcon", 0, 1e6, "default"))  # Table 1's variant takes no part
    write_ablations(records, tmp_path)
    (summary,) = json.loads((tmp_path / "ablations.json").read_text())
    assert summary["preset"] == "amount" and [row["setting"] for row in summary["rows"]] == [[50], [1000], [5000]]
    for row in summary["rows"]:
        for algo, method in row["methods"].items():
            values = finals[algo, row["setting"][0]]
            assert method["mean"] == pytest.approx(np.mean(values)) and method["std"] == pytest.approx(np.std(values))
    # ours' mean is the highest at 1000 pairs only (50: 200 against POfD's 233; 5000: 60 against Pre-train's 63.3)
    assert summary["ours_best"] == [1, 3]
    pofd = summary["improvement"]["pofd"]
    # the settings both ran, each with its first common number of seeds: 3 of ours and 2 of POfD
    expected = np.mean([pair_count(finals["softcon", n], finals["pofd", n][:2]) for n in (50, 1000)])
    assert pofd["probability"] == pytest.approx(expected) and pofd["runs"] == [3, 2] and pofd["settings"] == 2
    pretrain = summary["improvement"]["pretrain"]
    expected = np.mean([pair_count(finals["softcon", n], finals["pretrain", n]) for n in (50, 1000, 5000)])
    assert pretrain["probability"] == pytest.approx(expected)
    assert 0 <= pretrain["ci95"][0] <= pretrain["probability"] <= pretrain["ci95"][1] <= 1
    text = (tmp_path / "ablations.md").read_text()
    assert "| 1000 | 800 +- 81.6 (3) | 450 +- 350 (2) | 647 +- 457 (3) | Ours |" in text
    assert "Ours has the highest mean at 1 of the 3 settings it has run." in text
    assert (tmp_path / "ablations_HalfCheetah-v5.png").stat().st_size > 1000
    # a grid of Table 1 only: nothing is written
    write_ablations([r for r in records if r["variant"] == "default"], tmp_path / "table1")
    assert not (tmp_path / "table1").exists()


def test_tolerance_and_annealing_rows_count_the_step_cases_in_each_runs_log(tmp_path):
    cases = {  # (d0, eps, seed): the step case of every update of that run
        (1.0, None, 0): ["trpo"] * 5 + ["no_reward"],
        (1.0, None, 1): ["trpo"] * 3 + ["constrained"] * 3,
        (1e-3, None, 0): ["constrained"] * 4 + ["recovery"] * 2,
        (1e-3, 0.0, 0): ["constrained"] * 4 + ["recovery"] * 2,
        (1e-3, 0.0, 1): ["constrained"] * 6,
        (1e-3, 2e-3, 0): ["constrained"] * 6,
        (1e-3, 2e-3, 1): ["constrained"] * 5 + ["recovery"],
        (1e-3, 1e-3, 0): ["constrained"] * 6,
    }
    finals = {(1.0, None, 0): 500, (1.0, None, 1): 700, (1e-3, None, 0): 2000, (1e-3, 0.0, 0): 2000,
              (1e-3, 0.0, 1): 2500.5, (1e-3, 2e-3, 0): 3000, (1e-3, 2e-3, 1): 2400, (1e-3, 1e-3, 0): 2500.5}  # fmt: skip
    records = []
    for (d0, eps, seed), run_cases in cases.items():
        variant = f"d0={d0:g}" if eps is None else f"d0={d0:g},eps={eps:g}"
        record = _record("softcon", seed, finals[d0, eps, seed], variant)
        mmd2 = [0.1 * (len(run_cases) - update) for update in range(len(run_cases))]  # ends at 0.1
        _write_log(tmp_path / "runs" / record["run_id"], run_cases, mmd2)
        records.append(record)
    write_ablations(records, tmp_path)
    tolerance, annealing = json.loads((tmp_path / "ablations.json").read_text())
    assert tolerance["preset"] == "tolerance" and [row["setting"] for row in tolerance["rows"]] == [[1.0], [1e-3]]
    large = tolerance["rows"][0]["steps"]
    assert (
        large["runs"] == 2 and large["updates"] == 12 and large["step_cases"] == {"trpo": 8, "no_reward": 1, "constrained": 3}
    )
    assert large["last_mmd2_mean"] == pytest.approx(0.1)
    text = (tmp_path / "ablations.md").read_text()
    # per run: 8 / 2 TRPO steps, 3 / 2 constrained, no recovery, 1 / 2 no reward
    assert "| 1 | 500 | 700 | 600 +- 100 (2) | 4 / 1.5 / 0 / 0.5 | 0.1 |" in text
    rows = {tuple(row["setting"]): row for row in annealing["rows"]}
    assert list(rows) == [(1e-3, 0.0), (1e-3, 1e-3), (1e-3, 2e-3)]
    assert rows[1e-3, 2e-3]["tolerance_growth"] == pytest.approx((1 + 2e-3) ** 6)
    fixed, annealed = [2000, 2500.5], [3000, 2400, 2500.5]
    entry = annealing["annealed_vs_fixed"]["0.001"]
    assert entry["probability"] == pytest.approx(pair_count(annealed, fixed)) and entry["runs"] == [3, 2]
    # epsilon = 0 trains what the tolerance preset trains: seed 0 ran in both and ended at the same return
    assert annealing["repeats"] == [{"d0": 1e-3, "seed": 0, "tolerance": 2000.0, "annealing": 2000.0}]
    assert "1 of 1 pairs end at the same final return, the largest difference is 0.0." in text


def test_report_writes_the_ablations_beside_the_tables_and_their_curves(tmp_path):
    rng = np.random.default_rng(0)
    for (d0, seed), final in zip(product((0.1, 1e-6), (0, 1)), (3000, 3400, 1500, 1700), strict=True):
        spec = RunSpec("softcon", "HalfCheetah-v5", seed, 1000, f"d0={d0:g}")
        folder = tmp_path / "runs" / spec.run_id
        zoo_run_folder(folder, spec).mkdir(parents=True)
        record = {**spec.__dict__, "run_id": spec.run_id, "final_mean": float(final), "final_std": 1.0,
                  "final_episodes": 50, "steps_per_s": 100.0, "train_wall_s": 10.0}  # fmt: skip
        (folder / "final_eval.json").write_text(json.dumps(record))
        np.savez(zoo_run_folder(folder, spec) / "evaluations.npz", timesteps=np.array([500, 1000]),
                 results=rng.normal(size=(2, 3)), ep_lengths=np.ones((2, 3)))  # fmt: skip
    report(argparse.Namespace(out=str(tmp_path)))
    text = (tmp_path / "ablations.md").read_text()
    assert "### HalfCheetah-v5, 1,000 steps, tolerance" in text
    assert "| 0.1 | 3000 | 3400 | 3200 +- 200 (2) | - | - |" in text  # no train.log: no step cases
    assert text.index("| 0.1 |") < text.index("| 1e-06 |")  # the paper's order: d_0 from large to small
    assert (tmp_path / "ablations_HalfCheetah-v5.png").stat().st_size > 1000
