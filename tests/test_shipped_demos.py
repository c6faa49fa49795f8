"""The shipped demonstrations (``demos/<task>/``): their files match their manifests, and their policies replay them.

A replay is bit-exact only on a CPU like the recording one (MuJoCo's and torch's float kernels round differently
across CPUs, and most tasks are chaotic: a last-bit difference grows into another episode). So, as
``demos/README.md`` states:

- on any CPU: every file's contents against its manifest (pair and episode counts, episode starts, lengths, the
  returns recomputed from the stored rewards, the sha256 of each array); the first :data:`REPLAY_STEPS` steps of
  every episode replayed to :data:`REPLAY_RTOL` / :data:`REPLAY_ATOL`; whole replayed returns for the tasks that
  are not chaotic (:data:`PORTABLE_RETURN_RTOL`), skipped for the others;
- only where :func:`~sb3_softconstraint.common.versions.cpu_model` equals the manifest's ``recorded_on_cpu`` and the
  installed versions are the manifest's: the bit-exact replay of each file's first episode.

The installed versions include MuJoCo's: another MuJoCo steps differently enough that a whole episode drifts (under
4.1, Ant's imperfect episode ran 1000 steps instead of 608), while the first :data:`REPLAY_STEPS` steps stay within
the tolerances (every episode of every shipped file under MuJoCo 4.2.0 too).

The demonstrator policies are in the checkout and the sdist, not in the wheel: the replay tests skip without them.
"""

from __future__ import annotations

import json
import re
from pathlib import Path, PurePosixPath
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from sb3_softconstraint.common.demos import Demonstrations
from sb3_softconstraint.common.rollout import make_eval_env, rollout
from sb3_softconstraint.common.versions import cpu_model
from sb3_softconstraint.paper import DEMO_RETURNS
from sb3_softconstraint.shipped import DEMO_KINDS, data_dir, manifest, shipped_demos, shipped_tasks
from sb3_softconstraint.tools.experts import (
    array_digests,
    exact_replay_differences,
    load_demo_policy,
    main,
    package_versions,
)

MIN_PAIRS = {"imperfect": 1, "imperfect_many": 5_000, "expert": 5_000}  # minimum pairs of each file
#: (task, file) not shipped yet, with the reason; every other (task, file) must be there
PENDING: dict[tuple[str, str], str] = {}
#: the first steps of every replayed episode must match the file to these tolerances on any CPU. Measured on a CPU
#: other than the recording one: after 10 steps the largest deviation is < 1% of this tolerance (InvertedDoublePendulum,
#: the most chaotic task), while the next seed or the other policy exceeds it > 5 times from the first steps; after 20
#: steps InvertedDoublePendulum's deviation reaches 70% of it.
REPLAY_STEPS = 10
REPLAY_RTOL = REPLAY_ATOL = 1e-3
#: tasks whose whole episodes replay to a close return on any CPU, with the relative tolerance (MountainCar: 2-D
#: smooth dynamics, returns within 3e-7 on another CPU). The MuJoCo tasks are chaotic: an episode replayed on another
#: CPU may end at another step (Hopper's expert: 716 steps instead of 879, Ant's: 1000 instead of 608).
PORTABLE_RETURN_RTOL = {"MountainCarContinuous-v0": 1e-3}


def _cases(names: list[str]) -> list[Any]:
    cases = []
    for env_id in DEMO_RETURNS:
        for name in names:
            reason = PENDING.get((env_id, name))
            cases.append(pytest.param(env_id, name, marks=pytest.mark.skip(reason=reason)) if reason else (env_id, name))
    return cases


def _folder(env_id: str) -> Path:
    return data_dir("demos") / env_id


def _policy_or_skip(env_id: str, name: str) -> Any:
    try:
        return load_demo_policy(_folder(env_id), manifest(env_id), name)
    except FileNotFoundError as error:
        pytest.skip(f"no demonstrator policy to replay (an installed wheel ships the demos only): {error}")


def _episode_slices(entry: dict[str, Any]) -> list[slice]:
    ends = np.cumsum(entry["lengths"])
    return [slice(int(end - length), int(end)) for end, length in zip(ends, entry["lengths"], strict=True)]


def test_every_task_is_listed() -> None:
    assert shipped_tasks() == sorted(DEMO_RETURNS)
    for env_id in DEMO_RETURNS:
        entries = manifest(env_id)
        for name in DEMO_KINDS:
            pending = (env_id, name) in PENDING
            # a pending file is absent from the folder and the manifest; a shipped one is in both
            assert (name in entries) == shipped_demos(env_id, name).is_file() == (not pending), (env_id, name)
            assert pending or entries[name]["file"] == f"{name}.npz"


def _check_contents(path: Path, entry: dict[str, Any], env: gym.Env) -> None:
    """The file at ``path`` is what its manifest ``entry`` says."""
    demos = Demonstrations.load(path, env.observation_space, env.action_space)
    assert demos.n_pairs == entry["n_pairs"] == sum(entry["lengths"])
    assert demos.n_episodes == entry["n_episodes"] == len(entry["seeds"]) == len(entry["returns"])
    np.testing.assert_array_equal(np.flatnonzero(demos.episode_starts), [s.start for s in _episode_slices(entry)])
    np.testing.assert_array_equal(demos.episode_lengths(), entry["lengths"])
    # the manifest's returns are float64 sums of the float64 rewards; the file stores float32 rewards
    np.testing.assert_allclose(demos.episode_returns(), entry["returns"], rtol=1e-5, atol=1e-3)
    assert entry["mean_return"] == pytest.approx(np.mean(entry["returns"]), rel=1e-12)
    assert np.all(env.action_space.low <= demos.acts) and np.all(demos.acts <= env.action_space.high)
    assert array_digests(path) == entry["sha256"]


@pytest.mark.parametrize(("env_id", "name"), _cases(list(DEMO_KINDS)))
def test_demo_file_matches_manifest(env_id: str, name: str) -> None:
    entry = manifest(env_id)[name]
    assert entry["n_pairs"] >= MIN_PAIRS[name]
    _check_contents(shipped_demos(env_id, name), entry, gym.make(env_id))


def test_contents_check_catches_a_changed_array(tmp_path: Path) -> None:
    env_id = "Hopper-v5"
    entry = manifest(env_id)["imperfect"]
    with np.load(shipped_demos(env_id)) as archive:
        arrays = dict(archive)
    arrays["obs"] = arrays["obs"].copy()
    arrays["obs"][100, 3] += 1e-3  # counts, lengths and returns unchanged: only the digest sees it
    np.savez_compressed(tmp_path / "changed.npz", **arrays)
    with pytest.raises(AssertionError):
        _check_contents(tmp_path / "changed.npz", entry, gym.make(env_id))


#: a Windows absolute path: a drive letter, a colon and a separator
WINDOWS_PATH = re.compile(r"^[A-Za-z]:[\\/]")


def _is_absolute_path(word: str) -> bool:
    """A POSIX path below the root (a lone "/" is prose) or a Windows path with a drive."""
    return (word.startswith("/") and len(PurePosixPath(word).parts) > 1) or bool(WINDOWS_PATH.match(word))


def _strings(value: Any) -> list[str]:
    if isinstance(value, str):
        return [value]
    items = value.values() if isinstance(value, dict) else value if isinstance(value, list) else []
    return [text for item in items for text in _strings(item)]


def test_manifests_hold_no_machine_paths() -> None:
    """No absolute path, POSIX or Windows, in any value or any word of a recorded command."""
    for env_id in DEMO_RETURNS:
        words = [word for text in _strings(manifest(env_id)) for word in text.split()]
        absolute = [word for word in words if _is_absolute_path(word)]
        assert not absolute, (env_id, absolute)


@pytest.mark.parametrize("env_id", DEMO_RETURNS)
def test_imperfect_demo_is_close_to_paper(env_id: str) -> None:
    entries = manifest(env_id)
    (imperfect_return,) = entries["imperfect"]["returns"]
    assert entries["paper_demo_return"] == DEMO_RETURNS[env_id]
    assert abs(imperfect_return - DEMO_RETURNS[env_id]) <= 0.15 * abs(DEMO_RETURNS[env_id])


@pytest.mark.parametrize(("env_id", "name"), _cases(["expert"]))
def test_expert_is_better_than_imperfect(env_id: str, name: str) -> None:
    entries = manifest(env_id)
    (imperfect_return,) = entries["imperfect"]["returns"]
    assert entries[name]["mean_return"] > imperfect_return
    assert entries[name]["checkpoint_step"] > entries["imperfect"]["checkpoint_step"]


def _check_first_steps(env_id: str, name: str, policy: Any, seeds: list[int]) -> None:
    """The first REPLAY_STEPS steps of each episode of file ``name``, replayed by ``policy`` from ``seeds``."""
    entry = manifest(env_id)[name]
    demos = Demonstrations.load(shipped_demos(env_id, name))
    env = gym.wrappers.TimeLimit(make_eval_env(env_id), max_episode_steps=REPLAY_STEPS)
    for seed, episode in zip(seeds, _episode_slices(entry), strict=True):
        replay = rollout(*policy, env, seed)
        steps = min(REPLAY_STEPS, episode.stop - episode.start)
        assert len(replay) == steps, (seed, len(replay))
        for key in ("obs", "acts", "rews"):
            stored = getattr(demos, key)[episode][:steps]
            message = f"{key} of the episode with seed {seed}"
            np.testing.assert_allclose(getattr(replay, key), stored, rtol=REPLAY_RTOL, atol=REPLAY_ATOL, err_msg=message)


@pytest.mark.parametrize(("env_id", "name"), _cases(list(DEMO_KINDS)))
def test_first_steps_of_every_episode_replay(env_id: str, name: str) -> None:
    _check_first_steps(env_id, name, _policy_or_skip(env_id, name), manifest(env_id)[name]["seeds"])


def test_first_steps_check_catches_a_wrong_seed_or_policy() -> None:
    env_id = "Hopper-v5"
    seeds = manifest(env_id)["imperfect"]["seeds"]
    imperfect, expert = _policy_or_skip(env_id, "imperfect"), _policy_or_skip(env_id, "expert")
    with pytest.raises(AssertionError):
        _check_first_steps(env_id, "imperfect", imperfect, [seed + 1 for seed in seeds])
    with pytest.raises(AssertionError):
        _check_first_steps(env_id, "imperfect", expert, seeds)


@pytest.mark.parametrize(("env_id", "name"), _cases(list(DEMO_KINDS)))
def test_replayed_returns_of_non_chaotic_tasks(env_id: str, name: str) -> None:
    if env_id not in PORTABLE_RETURN_RTOL:
        pytest.skip(f"{env_id} is chaotic: whole replays are compared bit for bit on the recording CPU only")
    entry = manifest(env_id)[name]
    policy, env = _policy_or_skip(env_id, name), make_eval_env(env_id)
    returns = [rollout(*policy, env, seed).episode_return for seed in entry["seeds"]]
    np.testing.assert_allclose(returns, entry["returns"], rtol=PORTABLE_RETURN_RTOL[env_id])


def _bit_exact_here(entries: dict[str, Any]) -> bool:
    return entries.get("recorded_on_cpu") == cpu_model() and entries["versions"] == package_versions()


@pytest.mark.parametrize(("env_id", "name"), _cases(list(DEMO_KINDS)))
def test_bit_exact_replay_on_the_recording_cpu(env_id: str, name: str) -> None:
    entries = manifest(env_id)
    if not _bit_exact_here(entries):
        pytest.skip(
            f"bit-exact replay only on the recording CPU ({entries.get('recorded_on_cpu') or 'unknown'}) with the "
            f"recorded versions; this is {cpu_model()} with {package_versions()}"
        )
    _policy_or_skip(env_id, name)
    assert exact_replay_differences(_folder(env_id), entries, name) == []


def _stamp(folder: Path) -> dict[str, Any]:
    main(["stamp", "--env", "InvertedDoublePendulum-v5", "--out-dir", str(folder)])
    return json.loads((folder / "manifest.json").read_text())


def test_record_writes_cpu_and_digests_and_stamp_checks_them(tmp_path: Path) -> None:
    """A fresh recording replays bit for bit on the CPU that wrote it; ``stamp`` records a CPU only when it does."""
    run_dir, out = tmp_path / "run", tmp_path / "demos"
    common = ["--env", "InvertedDoublePendulum-v5", "--run-dir", str(run_dir)]
    main(["train", *common, "--hyperparams", "mujoco-defaults", "--total-timesteps", "2048", "--early-until", "0"]
         + ["--freq", "1024", "--n-eval-episodes", "1"])  # fmt: skip
    main(["record", *common, "--out-dir", str(out), "--n-candidates", "2", "--n-pairs", "60"])
    recorded = json.loads((out / "manifest.json").read_text())
    assert recorded["recorded_on_cpu"] == cpu_model() and _bit_exact_here(recorded)
    for name in DEMO_KINDS:
        assert recorded[name]["sha256"] == array_digests(out / f"{name}.npz")
        assert exact_replay_differences(out, recorded, name) == []
    # an unstamped manifest of files that replay here gets this CPU, and the digests it already had
    unstamped = {k: v for k, v in recorded.items() if k != "recorded_on_cpu"}
    (out / "manifest.json").write_text(json.dumps(unstamped))
    stamped = _stamp(out)
    assert stamped["recorded_on_cpu"] == cpu_model() and "stamped after recording" in stamped["recorded_on_cpu_note"]
    assert all(stamped[name]["sha256"] == recorded[name]["sha256"] for name in DEMO_KINDS)
    assert list(stamped).index("recorded_on_cpu") == list(stamped).index("versions") + 1
    # a wrong seed is a replay that differs: the CPU is not recorded
    unstamped["expert"]["seeds"][0] += 1
    assert exact_replay_differences(out, unstamped, "expert")
    (out / "manifest.json").write_text(json.dumps(unstamped))
    assert _stamp(out)["recorded_on_cpu"] is None
    # nor with other package versions
    unstamped["expert"]["seeds"][0] -= 1
    unstamped["versions"] = {**unstamped["versions"], "mujoco": "0.0"}
    (out / "manifest.json").write_text(json.dumps(unstamped))
    assert _stamp(out)["recorded_on_cpu"] is None


def test_cpu_model_reads_the_float_kernel_flags() -> None:
    cpuinfo = (
        "processor\t: 0\nvendor_id\t: GenuineIntel\ncpu family\t: 6\nmodel\t\t: 143\n"
        "model name\t: Intel(R) Xeon(R) Platinum 8480+\nflags\t\t: fpu sse4_2 avx avx2 fma avx512f amx_tile ht\n\n"
        "processor\t: 1\nmodel name\t: something else\n"
    )
    expected = "Intel(R) Xeon(R) Platinum 8480+ (GenuineIntel family 6 model 143; amx_tile avx avx2 avx512f fma sse4_2)"
    assert cpu_model(cpuinfo) == expected
    assert cpu_model("").endswith(")")  # no /proc/cpuinfo: platform.processor() and the OS
    assert cpu_model().startswith(cpu_model_name()) if cpu_model_name() else cpu_model()


def cpu_model_name() -> str:
    """This machine's /proc/cpuinfo model name, or "" where there is none."""
    path = Path("/proc/cpuinfo")
    lines = path.read_text().splitlines() if path.is_file() else []
    return next((line.partition(":")[2].strip() for line in lines if line.startswith("model name")), "")
