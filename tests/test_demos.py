"""Tests for sb3_softconstraint.common.demos."""

from __future__ import annotations

import dataclasses
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_softconstraint.common.demos import Demonstrations


@dataclasses.dataclass
class Traj:
    """Duck-typed stand-in for imitation's Trajectory: obs has one row more than acts."""

    obs: np.ndarray
    acts: np.ndarray
    rews: np.ndarray | None = None


def rollout(env_id: str, n_episodes: int, seed: int = 0, max_steps: int = 30) -> list[Traj]:
    """Random-policy trajectories (each cut after max_steps to keep the tests fast)."""
    env = gym.make(env_id)
    env.action_space.seed(seed)
    trajectories = []
    for ep in range(n_episodes):
        obs, _ = env.reset(seed=seed + ep)
        all_obs, acts, rews = [obs], [], []
        for _ in range(max_steps):
            action = env.action_space.sample()
            obs, reward, terminated, truncated, _ = env.step(action)
            all_obs.append(obs)
            acts.append(action)
            rews.append(reward)
            if terminated or truncated:
                break
        trajectories.append(Traj(np.array(all_obs), np.array(acts), np.array(rews)))
    env.close()
    return trajectories


def make_demos(lengths=(5, 3, 4), obs_dim: int = 2, offset: float = 0.0, with_rews: bool = True) -> Demonstrations:
    """Demos whose obs[:, 0] equals offset + row index, so rows can be identified after subsampling."""
    n = sum(lengths)
    obs = np.zeros((n, obs_dim), dtype=np.float32)
    obs[:, 0] = offset + np.arange(n)
    starts = np.zeros(n, dtype=bool)
    starts[np.cumsum((0,) + tuple(lengths[:-1]))] = True
    rews = np.arange(n, dtype=np.float32) if with_rews else None
    return Demonstrations(obs=obs, acts=np.ones((n, 1), dtype=np.float32), episode_starts=starts, rews=rews)


# ---------------------------------------------------------------------- construction and properties


def test_canonical_dtypes_and_properties():
    demos = make_demos()
    assert len(demos) == demos.n_pairs == 12
    assert demos.n_episodes == 3
    np.testing.assert_array_equal(demos.episode_lengths(), [5, 3, 4])
    np.testing.assert_allclose(demos.episode_returns(), [0 + 1 + 2 + 3 + 4, 5 + 6 + 7, 8 + 9 + 10 + 11])
    assert demos.obs.dtype == np.float32 and demos.acts.dtype == np.float32
    assert demos.episode_starts.dtype == np.bool_ and demos.rews.dtype == np.float32
    assert demos.obs_shape == (2,) and demos.act_shape == (1,)

    discrete = Demonstrations(
        obs=np.array([0, 3, 2]), acts=np.array([1, 0, 1], dtype=np.int32), episode_starts=np.array([1, 0, 0])
    )
    assert discrete.obs.dtype == np.int64 and discrete.acts.dtype == np.int64
    assert discrete.episode_starts.dtype == np.bool_
    assert discrete.rews is None
    float64 = Demonstrations(obs=np.zeros((2, 3)), acts=np.zeros((2, 1)), episode_starts=[True, False], rews=[1.0, 2.0])
    assert float64.obs.dtype == np.float32 and float64.rews.dtype == np.float32


def test_frozen_and_read_only_without_touching_caller_arrays():
    obs = np.zeros((3, 2), dtype=np.float32)
    demos = Demonstrations(obs=obs, acts=np.zeros((3, 1), dtype=np.float32), episode_starts=np.array([True, False, False]))
    with pytest.raises(dataclasses.FrozenInstanceError):
        demos.obs = obs  # type: ignore[misc]
    with pytest.raises(ValueError, match="read-only"):
        demos.obs[0, 0] = 1.0
    obs[0, 0] = 5.0  # the caller's array stays writeable
    with pytest.raises(TypeError, match="unhashable"):
        hash(demos)


def test_repr_is_compact():
    demos = make_demos(lengths=(5000,))
    text = repr(demos)
    assert "n_pairs=5000" in text and "n_episodes=1" in text and "float32" in text
    assert len(text) < 200


def test_episode_returns_without_rewards():
    demos = make_demos(with_rews=False)
    np.testing.assert_array_equal(demos.episode_lengths(), [5, 3, 4])
    with pytest.raises(ValueError, match="need rewards"):
        demos.episode_returns()


def test_equality_ignores_source_but_not_data():
    demos = make_demos()
    assert demos == dataclasses.replace(demos, source="somewhere.npz")
    assert demos != make_demos(offset=1.0)
    assert demos != make_demos(with_rews=False)
    assert demos != "not demos"


# ---------------------------------------------------------------------- validation errors


def _arrays(n: int = 4):
    return dict(
        obs=np.zeros((n, 3), dtype=np.float32),
        acts=np.zeros((n, 2), dtype=np.float32),
        episode_starts=np.eye(1, n, dtype=bool)[0],
        rews=np.zeros(n, dtype=np.float32),
    )


def test_empty_demonstrations():
    with pytest.raises(ValueError, match=r"empty \(0 pairs\).*record at least one trajectory"):
        Demonstrations(**_arrays(0))
    with pytest.raises(ValueError, match="empty"):
        Demonstrations.load([])


def test_length_mismatch():
    data = _arrays(10)
    data["acts"] = data["acts"][:9]
    with pytest.raises(ValueError, match="obs has 10 rows but acts has 9.*drop the final observation"):
        Demonstrations(**data)


@pytest.mark.parametrize("key", ["obs", "acts", "rews"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nan_and_inf(key, bad):
    data = _arrays(20)
    data[key][17] = bad
    with pytest.raises(ValueError, match=f"{key} contains NaN/inf at row 17"):
        Demonstrations(**data)


def test_episode_starts_errors():
    data = _arrays(4)
    data["episode_starts"] = np.array([True, False, False])
    with pytest.raises(ValueError, match=r"episode_starts has shape \(3,\) but must have shape \(4,\)"):
        Demonstrations(**data)
    data["episode_starts"] = np.array([[True, False, False, False]])
    with pytest.raises(ValueError, match="episode_starts has shape"):
        Demonstrations(**data)
    data["episode_starts"] = np.array([1, 0, 2, 0])
    with pytest.raises(ValueError, match="episode_starts must be boolean.*2"):
        Demonstrations(**data)
    data["episode_starts"] = np.zeros(4, dtype=bool)
    with pytest.raises(ValueError, match=r"episode_starts\[0\] is False.*set episode_starts\[0\] = True"):
        Demonstrations(**data)
    data["episode_starts"] = np.array([1.0, 0.0, 1.0, 0.0])  # 0/1 floats are accepted
    assert Demonstrations(**data).n_episodes == 2


def test_rews_and_type_errors():
    data = _arrays(4)
    data["rews"] = np.zeros(3)
    with pytest.raises(ValueError, match=r"rews has shape \(3,\) but must have shape \(4,\)"):
        Demonstrations(**data)
    data["rews"] = np.zeros((4, 1))
    with pytest.raises(ValueError, match="rews has shape"):
        Demonstrations(**data)
    data = _arrays(4)
    data["obs"] = np.array(["a", "b", "c", "d"])
    with pytest.raises(TypeError, match="obs has non-numeric dtype"):
        Demonstrations(**data)
    with pytest.raises(TypeError, match="source must be a str"):
        Demonstrations(**_arrays(4), source=3)  # type: ignore[arg-type]


# ---------------------------------------------------------------------- loading and saving


def test_npz_round_trip(tmp_path):
    demos = Demonstrations.from_trajectories(rollout("CartPole-v1", 3))
    path = demos.save(tmp_path / "demos.npz")
    loaded = Demonstrations.load(path)
    assert loaded == demos
    for name in ("obs", "acts", "episode_starts", "rews"):
        assert getattr(loaded, name).dtype == getattr(demos, name).dtype
    assert loaded.source == str(path.resolve())
    # numpy appends .npz; loading works with or without the suffix
    path2 = demos.save(tmp_path / "no_suffix")
    assert path2.name == "no_suffix.npz" and path2.exists()
    assert Demonstrations.load(str(tmp_path / "no_suffix")) == demos
    # without rewards the key is absent and rews stays None
    no_rews = dataclasses.replace(demos, rews=None)
    with np.load(no_rews.save(tmp_path / "norews.npz")) as archive:
        assert sorted(archive.files) == ["acts", "episode_starts", "obs"]
    assert Demonstrations.load(tmp_path / "norews.npz").rews is None


def test_save_that_fails_midway_keeps_the_previous_file(tmp_path, monkeypatch):
    first = Demonstrations.from_trajectories(rollout("CartPole-v1", 2))
    path = first.save(tmp_path / "demos.npz")

    def half_written(file, **arrays):  # what a full disk or a kill does: some bytes, then an error
        if hasattr(file, "write"):
            file.write(b"PK\x03\x04 truncated")
        else:
            Path(file).write_bytes(b"PK\x03\x04 truncated")
        raise OSError("No space left on device")

    monkeypatch.setattr(np, "savez_compressed", half_written)
    second = Demonstrations.from_trajectories(rollout("CartPole-v1", 3, seed=5))
    with pytest.raises(OSError, match="No space left"):
        second.save(path)
    monkeypatch.undo()
    assert Demonstrations.load(path) == first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demos.npz"]  # no partial file left behind
    assert Demonstrations.load(second.save(path)) == second


def test_npz_written_by_hand(tmp_path):
    path = tmp_path / "hand.npz"
    np.savez(path, obs=np.zeros((3, 2)), acts=np.array([0, 1, 1]), episode_starts=np.array([True, False, True]))
    demos = Demonstrations.load(path)
    assert demos.n_pairs == 3 and demos.n_episodes == 2 and demos.acts.dtype == np.int64


def test_missing_file(tmp_path):
    path = tmp_path / "nothing_here.npz"
    with pytest.raises(FileNotFoundError, match="nothing_here.npz.*record demonstrations"):
        Demonstrations.load(path)


def test_missing_key(tmp_path):
    path = tmp_path / "partial.npz"
    np.savez(path, obs=np.zeros((3, 2)), episode_starts=np.array([True, False, False]))
    with pytest.raises(ValueError, match=r"missing the key\(s\) \['acts'\].*keys found: \['obs', 'episode_starts'\]"):
        Demonstrations.load(path)
    with pytest.raises(ValueError, match=r"missing the key\(s\) \['acts', 'episode_starts'\]"):
        Demonstrations.load({"obs": np.zeros((3, 2)), "rews": np.zeros(3)})


def test_file_not_an_npz(tmp_path):
    text = tmp_path / "demos.npz"
    text.write_text("this is not a zip archive\n")
    with pytest.raises(ValueError, match="not a readable .npz archive"):
        Demonstrations.load(text)
    single = tmp_path / "single.npy"
    np.save(single, np.zeros(3))
    with pytest.raises(ValueError, match="single array, not an .npz archive"):
        Demonstrations.load(single)
    with pytest.raises(ValueError, match="is a directory"):
        Demonstrations.load(tmp_path)


def test_dict_input():
    data = _arrays(4)
    demos = Demonstrations.load(data)
    np.testing.assert_array_equal(demos.obs, data["obs"])
    np.testing.assert_array_equal(demos.rews, data["rews"])
    assert demos.source is None
    with pytest.warns(UserWarning, match=r"ignoring unrecognised key\(s\) \['rewards'\]"):
        Demonstrations.load({**data, "rewards": data["rews"]})


def test_trajectory_input():
    trajectories = [
        Traj(obs=np.arange(8.0).reshape(4, 2), acts=np.array([[0.1], [0.2], [0.3]]), rews=np.array([1.0, 2.0, 3.0])),
        Traj(obs=np.arange(100.0, 106.0).reshape(3, 2), acts=np.array([[0.4], [0.5]]), rews=np.array([4.0, 5.0])),
    ]
    demos = Demonstrations.load(trajectories)
    assert demos.n_pairs == 5 and demos.n_episodes == 2
    np.testing.assert_array_equal(demos.obs, np.concatenate([trajectories[0].obs[:3], trajectories[1].obs[:2]]))
    np.testing.assert_allclose(demos.acts[:, 0], [0.1, 0.2, 0.3, 0.4, 0.5])
    np.testing.assert_array_equal(demos.episode_starts, [True, False, False, True, False])
    np.testing.assert_allclose(demos.episode_returns(), [6.0, 9.0])

    # obs with T rows is accepted as is; a single trajectory object works too
    same_length = Traj(obs=np.arange(6.0).reshape(3, 2), acts=np.zeros((3, 1)))
    single = Demonstrations.load(same_length)
    np.testing.assert_array_equal(single.obs, same_length.obs)
    assert single.rews is None

    # rewards only on some trajectories: dropped with a warning
    with pytest.warns(UserWarning, match="only 1 of 2 trajectories have rewards"):
        assert Demonstrations.load([trajectories[0], same_length]).rews is None


def test_trajectory_errors():
    with pytest.raises(ValueError, match="trajectory 0 has 5 observations and 3 actions: expected 4"):
        Demonstrations.load([Traj(obs=np.zeros((5, 2)), acts=np.zeros((3, 1)))])
    with pytest.raises(ValueError, match="trajectory 1 has no actions"):
        Demonstrations.load([Traj(np.zeros((2, 2)), np.zeros((1, 1))), Traj(np.zeros((1, 2)), np.zeros((0, 1)))])
    with pytest.raises(ValueError, match=r"trajectory 1 has observations of shape \(3,\) but trajectory 0 has \(2,\)"):
        Demonstrations.load([Traj(np.zeros((2, 2)), np.zeros((1, 1))), Traj(np.zeros((2, 3)), np.zeros((1, 1)))])
    with pytest.raises(ValueError, match=r"trajectory 0 has rews of shape \(2,\) but 1 actions"):
        Demonstrations.load([Traj(np.zeros((2, 2)), np.zeros((1, 1)), rews=np.zeros(2))])
    with pytest.raises(TypeError, match="trajectory 0 .*no 'obs' and 'acts'"):
        Demonstrations.from_trajectories([object()])


def test_demonstrations_input_and_bad_type():
    demos = make_demos()
    assert Demonstrations.load(demos) is demos
    with pytest.raises(TypeError, match="cannot load demonstrations from a int"):
        Demonstrations.load(42)


# ---------------------------------------------------------------------- spaces


def test_check_spaces_pendulum_box():
    env = gym.make("Pendulum-v1")
    demos = Demonstrations.load(rollout("Pendulum-v1", 2), env.observation_space, env.action_space)
    assert demos.obs.shape[1:] == (3,) and demos.acts.shape[1:] == (1,)
    assert demos.obs.dtype == np.float32 and demos.acts.dtype == np.float32
    assert demos.check_spaces(env.observation_space, env.action_space) is demos

    # (T,) actions are accepted for a 1-dim Box and reshaped to (T, 1)
    flat = dataclasses.replace(demos, acts=demos.acts[:, 0])
    fixed = flat.check_spaces(env.observation_space, env.action_space)
    np.testing.assert_array_equal(fixed.acts, demos.acts)

    # actions outside the bounds are only a warning (the env clips them)
    outside = dataclasses.replace(demos, acts=demos.acts * 0 + 5.0)
    with pytest.warns(UserWarning, match=f"{demos.n_pairs} of {demos.n_pairs} demonstrated actions.*outside"):
        outside.check_spaces(action_space=env.action_space)
    below = dataclasses.replace(demos, acts=np.where(np.arange(demos.n_pairs)[:, None] == 3, -2.5, 0.0))
    with pytest.warns(UserWarning, match=f"1 of {demos.n_pairs} demonstrated actions \\(first at row 3\\)"):
        assert below.check_spaces(action_space=env.action_space).acts[3, 0] == -2.5  # kept raw, not clipped
    # observations outside the bounds are fine
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dataclasses.replace(demos, obs=demos.obs * 100).check_spaces(env.observation_space, env.action_space)


def test_wrong_obs_shape_for_box():
    env = gym.make("Pendulum-v1")
    demos = Demonstrations.from_trajectories(rollout("CartPole-v1", 1))  # 4-dim obs
    with pytest.raises(ValueError, match=r"obs rows have shape \(4,\) but .* has shape \(3,\).*frame stacking"):
        demos.check_spaces(observation_space=env.observation_space)
    with pytest.raises(ValueError, match="obs rows have shape"):
        Demonstrations.load(demos, env.observation_space, env.action_space)


def test_wrong_action_shape_for_box():
    box = spaces.Box(-1.0, 1.0, shape=(2,))
    demos = make_demos()  # (T, 1) actions
    with pytest.raises(ValueError, match=r"acts rows have shape \(1,\) but the action space .* has shape \(2,\)"):
        demos.check_spaces(action_space=box)
    discrete_acts = Demonstrations.from_trajectories(rollout("CartPole-v1", 1))
    with pytest.raises(ValueError, match=r"acts rows have shape \(\) but"):
        discrete_acts.check_spaces(action_space=box)


def test_check_spaces_cartpole_discrete():
    env = gym.make("CartPole-v1")
    demos = Demonstrations.load(rollout("CartPole-v1", 2), env.observation_space, env.action_space)
    assert demos.acts.dtype == np.int64 and demos.acts.ndim == 1
    assert set(np.unique(demos.acts)) <= {0, 1}

    # whole-number floats and (T, 1) columns are converted
    as_float = dataclasses.replace(demos, acts=demos.acts.astype(np.float32)[:, None])
    fixed = as_float.check_spaces(action_space=env.action_space)
    assert fixed.acts.dtype == np.int64
    np.testing.assert_array_equal(fixed.acts, demos.acts)


def test_discrete_action_errors():
    action_space = spaces.Discrete(2)
    base = make_demos(lengths=(4,))
    out_of_range = dataclasses.replace(base, acts=np.array([0, 1, 2, 7]))
    with pytest.raises(ValueError, match=r"acts values 2, 7 are outside the Discrete action space.*valid: 0\.\.1"):
        out_of_range.check_spaces(action_space=action_space)
    negative = dataclasses.replace(base, acts=np.array([0, -1, 1, 0]))
    with pytest.raises(ValueError, match="acts values -1 are outside"):
        negative.check_spaces(action_space=action_space)
    fractional = dataclasses.replace(base, acts=np.array([0.0, 0.5, 1.0, 0.25]))
    with pytest.raises(ValueError, match=r"acts must be whole numbers .* contains 0\.25, 0\.5"):
        fractional.check_spaces(action_space=action_space)
    with pytest.raises(ValueError, match=r"Discrete, which needs one integer per pair"):
        dataclasses.replace(base, acts=np.zeros((4, 2))).check_spaces(action_space=action_space)
    # Discrete with a non-zero start
    shifted = dataclasses.replace(base, acts=np.array([1, 2, 3, 1]))
    assert shifted.check_spaces(action_space=spaces.Discrete(3, start=1)).acts.dtype == np.int64
    with pytest.raises(ValueError, match="outside"):
        dataclasses.replace(base, acts=np.array([0, 1, 1, 1])).check_spaces(action_space=spaces.Discrete(3, start=1))


def test_discrete_observations():
    demos = Demonstrations(obs=np.array([0, 5, 15]), acts=np.array([1, 2, 3]), episode_starts=np.array([1, 0, 0]))
    checked = demos.check_spaces(spaces.Discrete(16), spaces.Discrete(4))
    assert checked.obs.dtype == np.int64 and checked.obs.shape == (3,)
    with pytest.raises(ValueError, match="obs values 16 are outside"):
        dataclasses.replace(demos, obs=np.array([0, 16, 3])).check_spaces(spaces.Discrete(16))
    with pytest.raises(ValueError, match=r"obs rows have shape \(2,\) but the observation space .* is Discrete"):
        make_demos().check_spaces(spaces.Discrete(16))


@pytest.mark.parametrize(
    "observation_space, action_space, what",
    [
        (spaces.Dict({"a": spaces.Box(-1, 1, (2,))}), None, "observation"),
        (None, spaces.MultiDiscrete([2, 3]), "action"),
        (None, spaces.MultiBinary(3), "action"),
        (spaces.Tuple([spaces.Discrete(2)]), None, "observation"),
    ],
)
def test_unsupported_spaces(observation_space, action_space, what):
    with pytest.raises(NotImplementedError, match=f"unsupported {what} space.*Box and Discrete"):
        make_demos().check_spaces(observation_space, action_space)


# ---------------------------------------------------------------------- subsample / mix / concatenate


def _rows(demos: Demonstrations) -> np.ndarray:
    """Original row ids of make_demos data (obs[:, 0])."""
    return demos.obs[:, 0].astype(int)


def test_subsample_size_unique_order_and_rewards():
    demos = make_demos(lengths=(40, 25, 35))
    sub = demos.subsample(30, seed=1)
    rows = _rows(sub)
    assert len(sub) == 30 and len(np.unique(rows)) == 30
    assert np.all(np.diff(rows) > 0)  # original temporal order
    np.testing.assert_array_equal(sub.rews, demos.rews[rows])
    assert sub.source is None
    full = demos.subsample(len(demos), seed=3)
    assert full == demos


def test_subsample_seed_determinism():
    demos = make_demos(lengths=(60, 40))
    np.testing.assert_array_equal(_rows(demos.subsample(20, seed=7)), _rows(demos.subsample(20, seed=7)))
    assert not np.array_equal(_rows(demos.subsample(20, seed=7)), _rows(demos.subsample(20, seed=8)))


def test_subsample_episode_starts_semantics():
    demos = make_demos(lengths=(5, 3, 4))  # original starts at rows 0, 5, 8
    for seed in range(20):
        sub = demos.subsample(7, seed=seed)
        rows = _rows(sub)
        expected = [True] + [rows[j] in (5, 8) or rows[j] != rows[j - 1] + 1 for j in range(1, len(rows))]
        np.testing.assert_array_equal(sub.episode_starts, expected)
    # deterministic check through the same rule on a known index set
    taken = demos._take(np.array([1, 2, 3, 5, 6, 9, 10]))
    np.testing.assert_array_equal(taken.episode_starts, [True, False, False, True, False, True, False])


def test_subsample_errors():
    demos = make_demos()
    with pytest.raises(ValueError, match="cannot subsample 13 pairs from demonstrations with only 12"):
        demos.subsample(13)
    with pytest.raises(ValueError, match="n must be >= 1"):
        demos.subsample(0)
    with pytest.raises(TypeError, match="n must be an int"):
        demos.subsample(0.5)  # type: ignore[arg-type]


@pytest.mark.parametrize("ratio", [0.0, 0.1, 0.25, 0.5, 0.75, 1.0, 0.333])
def test_mix_counts(ratio):
    imperfect = make_demos(lengths=(50, 50))
    expert = make_demos(lengths=(30, 70), offset=1000.0)
    mixed = imperfect.mix(expert, ratio, seed=0, n_pairs=80)
    rows = _rows(mixed)
    n_expert = round(ratio * 80)
    assert len(mixed) == 80
    assert np.count_nonzero(rows >= 1000) == n_expert
    assert np.count_nonzero(rows < 1000) == 80 - n_expert
    assert len(np.unique(rows)) == 80
    assert mixed.episode_starts[0]


def test_mix_extremes_and_defaults():
    imperfect = make_demos(lengths=(20,))
    expert = make_demos(lengths=(30,), offset=1000.0)
    assert np.all(_rows(imperfect.mix(expert, 0.0, seed=0)) < 1000)
    only_expert = imperfect.mix(expert, 1.0, seed=0)
    assert len(only_expert) == 20 and np.all(_rows(only_expert) >= 1000)
    a, b = imperfect.mix(expert, 0.4, seed=5), imperfect.mix(expert, 0.4, seed=5)
    assert a == b


@pytest.mark.parametrize("ratio", [-0.1, 1.5, float("nan"), "0.5", True])
def test_mix_invalid_ratio(ratio):
    demos = make_demos()
    with pytest.raises(ValueError, match="ratio must be a number in"):
        demos.mix(make_demos(offset=100.0), ratio)


def test_mix_errors():
    demos = make_demos(lengths=(10,))
    with pytest.raises(ValueError, match="needs 8 pairs from other, which has only 5"):
        demos.mix(make_demos(lengths=(5,)), 0.8)
    with pytest.raises(ValueError, match="observations of shape"):
        demos.mix(make_demos(lengths=(10,), obs_dim=3), 0.5)
    with pytest.raises(ValueError, match="disagree on the acts dtype"):
        demos.mix(dataclasses.replace(demos, acts=np.zeros((10, 1), dtype=np.int64)), 0.5)
    with pytest.raises(TypeError, match="other must be Demonstrations"):
        demos.mix(_arrays(10), 0.5)  # type: ignore[arg-type]
    with pytest.warns(UserWarning, match="dropping all rewards"):
        assert demos.mix(make_demos(lengths=(10,), with_rews=False), 0.5).rews is None


def test_concatenate():
    first, second = make_demos(lengths=(3, 2)), make_demos(lengths=(4,), offset=100.0)
    joined = Demonstrations.concatenate([first, second])
    assert len(joined) == 9 and joined.n_episodes == 3
    np.testing.assert_array_equal(joined.episode_lengths(), [3, 2, 4])
    np.testing.assert_array_equal(joined.rews, np.concatenate([first.rews, second.rews]))
    with pytest.raises(ValueError, match="at least one"):
        Demonstrations.concatenate([])
    with pytest.raises(TypeError, match="item 1 is a dict"):
        Demonstrations.concatenate([first, _arrays(3)])  # type: ignore[list-item]


# ---------------------------------------------------------------------- Minari


def _write_minari_dataset(dataset_id: str, use_collector: bool) -> list[Traj]:
    minari = pytest.importorskip("minari")
    pytest.importorskip("h5py")  # minari's default storage backend (minari[hdf5])
    env = gym.make("CartPole-v1")
    metadata = dict(algorithm_name="random", author="tests", author_email="tests@example.com", code_permalink="none")
    metadata["description"] = "tiny test dataset"
    if use_collector:
        pytest.importorskip("jax")  # DataCollector needs minari[create]
        collector = minari.DataCollector(env)
        trajectories = []
        for ep in range(3):
            obs, _ = collector.reset(seed=ep)
            all_obs, acts, rews, done = [obs], [], [], False
            while not done:
                action = collector.action_space.sample()
                obs, reward, terminated, truncated, _ = collector.step(action)
                all_obs.append(obs)
                acts.append(action)
                rews.append(reward)
                done = terminated or truncated
            trajectories.append(Traj(np.array(all_obs), np.array(acts), np.array(rews)))
        collector.create_dataset(dataset_id=dataset_id, eval_env="CartPole-v1", **metadata)
        return trajectories
    from minari.data_collector import EpisodeBuffer

    trajectories = rollout("CartPole-v1", 3, max_steps=500)
    buffers = [
        EpisodeBuffer(
            id=i,
            observations=t.obs,
            actions=t.acts,
            rewards=t.rews,
            terminations=np.eye(1, len(t.acts), len(t.acts) - 1, dtype=bool)[0],
            truncations=np.zeros(len(t.acts), dtype=bool),
        )
        for i, t in enumerate(trajectories)
    ]
    minari.create_dataset_from_buffers(dataset_id, buffers, env=env, eval_env="CartPole-v1", **metadata)
    return trajectories


@pytest.mark.parametrize("use_collector", [False, True], ids=["buffers", "DataCollector"])
def test_minari_local_dataset(tmp_path, monkeypatch, use_collector):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    dataset_id = "cartpole/test-v0"
    trajectories = _write_minari_dataset(dataset_id, use_collector)
    demos = Demonstrations.load(f"minari:{dataset_id}")
    expected = Demonstrations.from_trajectories(trajectories)
    assert demos == expected
    assert demos.source == f"minari:{dataset_id}"
    assert demos.acts.dtype == np.int64  # checked against the dataset's own Discrete action space
    np.testing.assert_array_equal(demos.episode_lengths(), [len(t.acts) for t in trajectories])
    by_path = Demonstrations.load(f"minari:{tmp_path / dataset_id}")
    assert by_path == expected
    env = gym.make("Pendulum-v1")
    with pytest.raises(ValueError, match="obs rows have shape"):
        Demonstrations.load(f"minari:{dataset_id}", observation_space=env.observation_space)


def test_minari_missing_dataset(tmp_path, monkeypatch):
    pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="'nothing/here-v0' is not available locally.*minari download"):
        Demonstrations.load("minari:nothing/here-v0")


def test_minari_not_installed(monkeypatch):
    monkeypatch.setitem(sys.modules, "minari", None)  # makes `import minari` raise ImportError
    with pytest.raises(ImportError, match=r"pip install sb3_softconstraint\[minari\]"):
        Demonstrations.load("minari:anything-v0")
