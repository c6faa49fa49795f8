"""The diagnostics plot reads SB3's stdout log tables exactly as the same logger's progress.csv."""

import subprocess
import sys

import pytest
from stable_baselines3.common.logger import CSVOutputFormat, HumanOutputFormat, Logger

from sb3_softconstraint.tools.diagnostics import read_updates, summarise


def _log_both(folder):
    text, table = folder / "train.log", folder / "progress.csv"
    with open(text, "w") as stream:
        logger = Logger(str(folder), [HumanOutputFormat(stream), CSVOutputFormat(str(table))])
        logger.record("time/total_timesteps", 0)
        logger.record("rollout/ep_rew_mean", 1.5)
        logger.dump(0)  # SB3 dumps once before the first update: no train/ keys
        for update in range(1, 4):
            logger.record("time/total_timesteps", 2048 * update)
            logger.record("rollout/ep_len_mean", 10.0 + update)
            logger.record("rollout/ep_rew_mean", -0.25 * update)
            logger.record("train/mmd2", [0.4, 0.05, 0.2][update - 1])
            logger.record("train/tolerance", 0.04)
            logger.record("train/step_case", "recovery" if update < 3 else "constrained", exclude="tensorboard")
            logger.record("train/lagrange_nu", [0.0, 0.0, 2.5][update - 1])
            logger.record("train/is_line_search_success", float(update != 2))
            logger.record("train/line_search_shrinks", [0, 10, 1][update - 1])
            logger.dump(2048 * update)
        logger.close()
    return text, table


def test_stdout_log_gives_the_rows_of_progress_csv(tmp_path):
    text, table = _log_both(tmp_path)
    from_text, from_csv = read_updates(text), read_updates(table)
    assert len(from_text) == len(from_csv) == 3
    for parsed, reference in zip(from_text, from_csv, strict=True):
        for key, value in reference.items():
            if value == "":
                continue
            if key == "train/step_case":
                assert parsed[key] == value
            else:
                assert float(parsed[key]) == pytest.approx(
                    float(value), rel=5e-3
                )  # the stdout logger prints 3 significant digits


def test_cli_plots_one_run_and_a_comparison_and_rejects_bad_logs(tmp_path):
    text, table = _log_both(tmp_path)
    command = [sys.executable, "-m", "sb3_softconstraint.tools.diagnostics"]
    subprocess.run(command + [str(table), "--out", str(tmp_path / "one.png")], check=True)
    subprocess.run(command + [str(text), str(table), "--labels", "a", "b", "--out", str(tmp_path / "two.png")], check=True)
    assert (tmp_path / "one.png").stat().st_size > 0 and (tmp_path / "two.png").stat().st_size > 0
    empty = tmp_path / "empty.log"
    empty.write_text("nothing logged\n")
    failed = subprocess.run(command + [str(empty), "--out", str(tmp_path / "x.png")], capture_output=True, text=True)
    assert failed.returncode != 0 and "no update rows" in failed.stderr
    failed = subprocess.run(
        command + [str(tmp_path / "missing.csv"), "--out", str(tmp_path / "x.png")], capture_output=True, text=True
    )
    assert failed.returncode != 0 and "no such file" in failed.stderr


def test_summary_counts_cases_line_search_and_active_constraint(tmp_path):
    text, table = _log_both(tmp_path)
    for log in (text, table):
        summary = summarise(log)
        assert summary["updates"] == 3
        assert summary["step_cases"] == {"recovery": 2, "constrained": 1}
        assert summary["line_search_rejected"] == 1
        assert summary["line_search_mean_shrinks"] == pytest.approx(11 / 3)
        assert summary["constraint_active_fraction"] == pytest.approx(1 / 3)
        assert summary["first_mmd2"] == pytest.approx(0.4) and summary["last_mmd2"] == pytest.approx(0.2)
        assert summary["min_mmd2"] == pytest.approx(0.05)
        assert summary["last_ep_rew_mean"] == pytest.approx(-0.75)
        assert summary["last_sparse_ep_rew_mean"] is None and summary["last_action_std"] is None


def test_one_run_plot_reads_episode_statistics_from_every_dump(tmp_path):
    """An evaluation dumps mid-rollout with the last update's train/ keys and no rollout/ keys."""
    from sb3_softconstraint.tools.diagnostics import plot_progress

    text = tmp_path / "train.log"
    with open(text, "w") as stream:
        logger = Logger(str(tmp_path), [HumanOutputFormat(stream)])
        for update in range(1, 4):
            logger.record("time/total_timesteps", 2048 * update)
            logger.record("rollout/ep_rew_mean", float(update))
            logger.record("train/mmd2", 0.1)
            logger.record("train/tolerance", 0.05)
            logger.record("train/step_case", "trpo", exclude="tensorboard")
            logger.dump(2048 * update)
            logger.record("time/total_timesteps", 2048 * update + 100)
            logger.record("eval/mean_reward", 3.0)
            logger.record("train/mmd2", 0.1)
            logger.record("train/tolerance", 0.05)
            logger.record("train/step_case", "trpo", exclude="tensorboard")
            logger.dump(2048 * update + 100)
        logger.close()
    plot_progress(text, tmp_path / "one.png")
    assert (tmp_path / "one.png").stat().st_size > 0


def _log_pofd(folder, accuracy, bonus):
    """A POfD-like stdout log: the discriminator's accuracy and bonus per batch, no MMD^2."""
    text = folder / "pofd.log"
    with open(text, "w") as stream:
        logger = Logger(str(folder), [HumanOutputFormat(stream)])
        for batch, (right, extra) in enumerate(zip(accuracy, bonus, strict=True), start=1):
            logger.record("time/total_timesteps", 2048 * batch)
            logger.record("rollout/ep_rew_mean", -1.0 * batch)
            logger.record("rollout/sparse_ep_rew_mean", 0.5 * batch)
            logger.record("train/std", 1.0 + 0.1 * batch)
            logger.record("train/discriminator_accuracy", right)
            logger.record("train/pofd_bonus_mean", extra)
            logger.dump(2048 * batch)
        logger.close()
    return text


def test_summary_finds_when_pofd_discriminator_separates(tmp_path):
    # batches 1-4 break the run of separated batches (0.97 < 0.99 at batch 4); from batch 5 on, 10 in a row
    accuracy = [0.8, 0.9, 0.995, 0.97] + [0.99, 1.0, 1.0, 0.999, 1.0, 1.0, 0.99, 1.0, 1.0, 1.0, 0.5]
    bonus = [0.3] + [0.1] * 13 + [2e-4]
    summary = summarise(_log_pofd(tmp_path, accuracy, bonus))
    assert summary["updates"] == 15
    assert summary["discriminator_separated_at"] == 5
    assert summary["first_discriminator_accuracy"] == pytest.approx(0.8)
    assert summary["first_pofd_bonus"] == pytest.approx(0.3) and summary["last_pofd_bonus"] == pytest.approx(2e-4)
    assert summary["first_mmd2"] is None
    # where the run ended: the last batch's episode returns and action std
    assert summary["last_ep_rew_mean"] == pytest.approx(-15.0)
    assert summary["last_sparse_ep_rew_mean"] == pytest.approx(7.5)
    assert summary["last_action_std"] == pytest.approx(2.5)
    # nine separated batches at the end are not ten: never separated
    never = summarise(_log_pofd(tmp_path, [0.5] + [1.0] * 9, [0.1] * 10))
    assert never["discriminator_separated_at"] is None
    # an MMD method's log has no discriminator
    text, _ = _log_both(tmp_path)
    assert summarise(text)["discriminator_separated_at"] is None and summarise(text)["first_pofd_bonus"] is None


def test_cli_summarises_a_pofd_log_and_refuses_to_plot_it(tmp_path):
    log = _log_pofd(tmp_path, [0.5, 1.0], [0.2, 0.1])
    command = [sys.executable, "-m", "sb3_softconstraint.tools.diagnostics", str(log)]
    summary = subprocess.run(command + ["--summary"], capture_output=True, text=True, check=True).stdout
    assert '"first_pofd_bonus": 0.2' in summary
    failed = subprocess.run(command + ["--out", str(tmp_path / "x.png")], capture_output=True, text=True)
    assert failed.returncode != 0 and "no train/mmd2 to plot" in failed.stderr
