"""What a pip-installed package relies on: the package list and package data of setup.cfg, the shipped-data lookup
and demo handles, and the one console script. (.ci/wheel_smoke.sh installs the built wheel and uses it.)"""

import configparser
import fnmatch
import importlib
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from setuptools import find_packages

from sb3_softconstraint import Demonstrations, shipped
from sb3_softconstraint.cli import COMMANDS
from sb3_softconstraint.cli import main as cli_main

REPO = Path(__file__).resolve().parents[1]
SETUP = configparser.ConfigParser()
SETUP.read(REPO / "setup.cfg")


def _listed(section: str, key: str) -> list[str]:
    return [line.strip() for line in SETUP[section][key].splitlines() if line.strip()]


def test_setup_cfg_lists_every_subpackage_and_maps_the_data_folders():
    code = set(find_packages(where=str(REPO), include=["sb3_softconstraint*"]))
    assert set(_listed("options", "packages")) == code | {"sb3_softconstraint.demos", "sb3_softconstraint.hyperparams"}
    mapping = dict(line.replace(" ", "").split("=") for line in _listed("options", "package_dir"))
    assert mapping == {"sb3_softconstraint.demos": "demos", "sb3_softconstraint.hyperparams": "hyperparams"}


def _package_data(package: str) -> list[str]:
    return [pattern.strip() for pattern in SETUP["options.package_data"][package].split(",")]


def test_package_data_carries_demos_manifests_calibration_and_every_yml_but_not_the_policies():
    demos = REPO / "demos"
    patterns = _package_data("sb3_softconstraint.demos")
    carried = {path for path in demos.rglob("*") if path.is_file()
               and any(fnmatch.fnmatch(str(path.relative_to(demos)), pattern) for pattern in patterns)}  # fmt: skip
    for task in shipped.shipped_tasks():
        for kind in shipped.DEMO_KINDS:
            assert demos / task / f"{kind}.npz" in carried
        assert demos / task / "manifest.json" in carried
    assert demos / "calibration.json" in carried
    assert not [path for path in carried if path.suffix in (".zip", ".pkl")]
    ymls = {path.name for path in (REPO / "hyperparams").glob("*.yml")}
    assert len(ymls) == 8
    yml_patterns = _package_data("sb3_softconstraint.hyperparams")
    assert all(any(fnmatch.fnmatch(name, pattern) for pattern in yml_patterns) for name in ymls)


def test_the_console_script_is_declared_for_the_cli():
    (line,) = _listed("options.entry_points", "console_scripts")
    assert line.replace(" ", "") == "sb3-softcon=sb3_softconstraint.cli:main"


# ------------------------------------------------------------------------------------------- shipped data
def test_data_folders_are_found_from_any_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert (shipped.data_dir("demos") / "calibration.json").is_file()
    assert shipped.hyperparams_file("softcon").name == "softcon.yml"
    assert shipped.hyperparams_file("no_such_algo") is None
    assert shipped.shipped_tasks() == sorted(
        ["MountainCarContinuous-v0", "InvertedDoublePendulum-v5", "Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5"]
    )
    with pytest.raises(ValueError, match="'demos' or 'hyperparams'"):
        shipped.data_dir("results")  # type: ignore[arg-type]


def test_installed_package_data_wins_over_the_checkout(tmp_path, monkeypatch):
    installed = tmp_path / "sb3_softconstraint"
    (installed / "hyperparams").mkdir(parents=True)
    monkeypatch.setattr(shipped.resources, "files", lambda package: installed)
    assert shipped.data_dir("hyperparams") == installed / "hyperparams"
    assert shipped.data_dir("demos") == REPO / "demos"  # absent from this "install": the checkout's


def test_demo_handles_load_from_any_folder_and_keep_the_handle_as_source(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    imperfect = Demonstrations.load("Hopper-v5")
    assert imperfect.source == "Hopper-v5/imperfect"
    assert len(imperfect) == shipped.manifest("Hopper-v5")["imperfect"]["n_pairs"]
    expert = Demonstrations.load("Hopper-v5/expert")
    assert expert.source == "Hopper-v5/expert" and len(expert) > len(imperfect)
    assert shipped.shipped_demos("Hopper-v5", "expert") == shipped.data_dir("demos") / "Hopper-v5" / "expert.npz"
    # the checkout-relative paths of older hyperparameter files and saved models still resolve
    assert Demonstrations.load("demos/Hopper-v5/imperfect.npz").source == "Hopper-v5/imperfect"


def test_a_path_is_still_a_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    own = Demonstrations.load("Hopper-v5/expert")
    Path("Hopper-v5").mkdir()
    path = Demonstrations(obs=own.obs[:7], acts=own.acts[:7], episode_starts=own.episode_starts[:7]).save("Hopper-v5/expert")
    loaded = Demonstrations.load("Hopper-v5/expert.npz")
    assert len(loaded) == 7 and loaded.source == str(path.resolve())
    assert shipped.demo_handle("Hopper-v5/expert.npz") is None


def test_unknown_handles_say_what_is_shipped(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match=r"shipped demo by its handle.*Hopper-v5.*imperfect_many"):
        Demonstrations.load("Hoper-v5")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        Demonstrations.load("Hopper-v5/best")
    with pytest.raises(ValueError, match="shipped kinds are"):
        shipped.shipped_demos("Hopper-v5", "best")
    with pytest.raises(ValueError, match="shipped tasks are"):
        shipped.shipped_demos("Pendulum-v1")


# ------------------------------------------------------------------------------------------- command line
def test_every_command_has_a_main():
    for module, _ in COMMANDS.values():
        assert callable(importlib.import_module(module).main)


def test_the_package_root_holds_the_library_and_no_compatibility_module():
    modules = {path.stem for path in (REPO / "sb3_softconstraint").glob("*.py")}
    assert modules == {"__init__", "cli", "paper", "shipped", "softcon"}


@pytest.mark.parametrize("name", ["imperfect", "expert"])
def test_the_shipped_ant_policies_load_and_read_the_observation_prefix(name):
    """The Ant-v5 demonstrators were trained by ``experts`` run as a script: their features extractor is pickled by
    value, so they load under any module layout of this package, and still read the first 27 entries only."""
    from sb3_softconstraint.tools.experts import load_demo_policy

    try:
        model, _ = load_demo_policy(shipped.data_dir("demos") / "Ant-v5", shipped.manifest("Ant-v5"), name)
    except FileNotFoundError as error:
        pytest.skip(f"no demonstrator policy (an installed wheel ships the demos only): {error}")
    extractor = model.policy.features_extractor
    assert type(extractor).__name__ == "ObservationPrefix" and extractor.features_dim == 27
    observations = torch.randn(3, 105)
    changed = observations.clone()
    changed[:, 27:] += 10.0
    torch.testing.assert_close(model.policy.extract_features(changed), observations[:, :27])
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("sb3_softconstraint.experts")


def test_cli_usage_and_unknown_commands(capsys):
    with pytest.raises(SystemExit) as stop:
        cli_main(["--help"])
    usage = capsys.readouterr().out
    assert stop.value.code == 0 and all(name in usage for name in COMMANDS)
    with pytest.raises(SystemExit) as stop:
        cli_main(["trian"])
    assert stop.value.code == 2 and "unknown command 'trian'" in capsys.readouterr().err


def test_cli_hands_each_command_its_arguments(tmp_path):
    """``sb3-softcon benchmark report`` reaches the benchmark's own parser with the rest of the command line."""
    result = subprocess.run(
        [sys.executable, "-m", "sb3_softconstraint.cli", "benchmark", "report", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert result.returncode != 0 and f"no finished runs under {tmp_path / 'runs'}" in result.stderr
