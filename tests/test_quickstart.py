"""``sb3-softcon quickstart``: a progress bar while it trains, and a result a newcomer can read: the final return
beside the random policy's, the demonstration's and the paper's."""

import json
import re
from pathlib import Path

import pytest

from sb3_softconstraint.paper import TABLE1
from sb3_softconstraint.tools.quickstart import main, reference_returns

DEMOS = Path(__file__).resolve().parents[1] / "demos"
IDP = "InvertedDoublePendulum-v5"


def test_references_are_the_calibration_the_manifest_and_table1():
    calibration = json.loads((DEMOS / "calibration.json").read_text())
    hopper = json.loads((DEMOS / "Hopper-v5" / "manifest.json").read_text())
    references = reference_returns("Hopper-v5", "Hopper-v5/expert")
    assert references == {
        "random_policy": calibration["Hopper-v5"]["random_policy"]["dense_mean"],
        "demonstration": hopper["expert"]["mean_return"],
        "paper_table1": TABLE1["softcon"]["Hopper-v5"][0],
    }
    assert reference_returns("Hopper-v5", "Hopper-v5")["demonstration"] == hopper["imperfect"]["mean_return"]
    assert reference_returns("Pendulum-v1", "my_demos.npz") == dict.fromkeys(references)


@pytest.mark.parametrize("tables", [False, True], ids=["progress_bar", "tables"])
def test_quickstart_prints_the_result_beside_its_references(tmp_path, capsys, tables):
    args = ["--env", IDP, "--timesteps", "2048", "--n-envs", "1", "--eval-episodes", "2", "--log-dir", str(tmp_path)]
    main(args + (["--tables"] if tables else []))
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["references"] == reference_returns(IDP, IDP)
    lines = out.splitlines()
    assert f"{summary['dense_return_mean']:.1f} +- {summary['dense_return_std']:.1f}" in out
    for key in ("random_policy", "demonstration", "paper_table1"):
        assert any(line.rstrip().endswith(f" {summary['references'][key]:.1f}") for line in lines), key
    assert bool(re.search(r"^\| +mmd2 +\| ", out, re.M)) is tables  # SB3's per-update table only when asked for
    assert (tmp_path / "progress.csv").read_text().count("\n") >= 2  # the logs are written either way
