"""Demonstration data for learning from imperfect demonstrations.

The soft-expert-guidance method (Jing et al., AAAI 2020) only needs state-action pairs from a demonstrator,
optionally with the dense rewards observed while recording them. :class:`Demonstrations` holds those pairs
as raw (un-normalised) numpy arrays, validates them once, and can load them from several common formats:

* an ``.npz`` archive with the keys ``obs``, ``acts``, ``episode_starts`` and optionally ``rews``
  (what :meth:`Demonstrations.save` writes);
* a dict with the same keys;
* a sequence of trajectory objects with ``obs`` / ``acts`` (and optionally ``rews``) attributes, such as
  ``imitation.data.types.Trajectory``;
* a Minari dataset, addressed as ``"minari:<dataset id>"`` or ``"minari:<local dataset directory>"``.

Layout: row ``t`` of ``obs`` is the observation in which action ``acts[t]`` was taken and ``rews[t]`` is the
reward received for it. ``episode_starts[t]`` is True when row ``t`` is the first pair of a trajectory, so
episodes are the contiguous blocks that begin at each True entry (and ``episode_starts[0]`` is always True).
The final observation of each trajectory, which has no action, is not stored.
"""

from __future__ import annotations

import dataclasses
import numbers
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from sb3_softconstraint import shipped

__all__ = ["Demonstrations", "NPZ_KEYS"]

#: Keys of the ``.npz`` / dict format; ``rews`` is optional.
NPZ_KEYS = ("obs", "acts", "episode_starts", "rews")
_REQUIRED_KEYS = ("obs", "acts", "episode_starts")
_MINARI_PREFIX = "minari:"
_SUPPORTED_SPACES = "supported are Box and Discrete observation spaces, and Box and Discrete action spaces"
_RECORD_HINT = (
    "record demonstrations by rolling out the demonstrator and saving them with "
    "Demonstrations(obs=..., acts=..., episode_starts=..., rews=...).save(path)"
)


def _first_bad_row(array: np.ndarray) -> int | None:
    """Index of the first row of ``array`` holding a NaN or infinite value, or None if all are finite."""
    if not np.issubdtype(array.dtype, np.floating):
        return None
    finite = np.isfinite(array.reshape(len(array), -1)).all(axis=1)
    if finite.all():
        return None
    return int(np.argmin(finite))


def _read_only(array: np.ndarray) -> np.ndarray:
    """A read-only view of ``array`` (the caller's array itself stays writeable)."""
    view = array.view()
    view.setflags(write=False)
    return view


def _as_numeric(name: str, value: Any) -> np.ndarray:
    try:
        array = np.asarray(value)
    except Exception as exc:  # ragged nested lists and the like
        raise TypeError(f"{name} could not be converted to a numpy array ({exc}): pass a numeric array") from exc
    if array.dtype == object or not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
        raise TypeError(
            f"{name} has non-numeric dtype {array.dtype}: pass a numeric array (dict or tuple observations are not "
            f"supported; flatten them first, e.g. with gymnasium.wrappers.FlattenObservation)"
        )
    if array.ndim == 0:
        raise ValueError(f"{name} is a scalar: it must have one row per state-action pair")
    return array


def _is_integral(array: np.ndarray) -> bool:
    return np.issubdtype(array.dtype, np.integer) or array.dtype == np.bool_


def _non_integer_values(array: np.ndarray) -> np.ndarray:
    """Distinct entries of a float array that are not whole numbers (empty for integer arrays)."""
    if _is_integral(array):
        return array[:0]
    return np.unique(array[array != np.round(array)])


def _preview(values: np.ndarray, limit: int = 5) -> str:
    values = np.unique(values)
    shown = ", ".join(repr(v.item()) for v in values[:limit])
    return shown + (f", ... ({len(values)} distinct)" if len(values) > limit else "")


def _check_integer_param(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


@dataclasses.dataclass(frozen=True, eq=False)
class Demonstrations:
    """Raw state-action pairs recorded from a (possibly imperfect) demonstrator.

    Arrays are stored without normalisation. On construction they are validated and converted to canonical
    dtypes: ``obs`` becomes int64 when it is one-dimensional and integer-valued in dtype (a Discrete
    observation space), float32 otherwise; ``acts`` becomes int64 when its dtype is integer or bool (Discrete
    actions), float32 otherwise; ``episode_starts`` becomes bool; ``rews`` becomes float32. The stored arrays
    are read-only views (no copy is made when the input already has the canonical dtype).

    Equality (``==``) compares the data arrays and ignores ``source``.

    :param obs: observations, shape ``(T, *obs_shape)`` (``(T,)`` for Discrete observations)
    :param acts: actions taken in ``obs``, shape ``(T, *act_shape)`` (``(T,)`` for Discrete actions)
    :param episode_starts: shape ``(T,)``, True where a trajectory begins; ``episode_starts[0]`` must be True
    :param rews: optional dense rewards received for each pair, shape ``(T,)``
    :param source: optional description of where the data came from (a shipped demo's handle, an absolute
        ``.npz`` path or ``"minari:<id>"``), so that a trained model can store this reference instead of the
        arrays. Data derived from other demonstrations (subsample, mix, concatenate) has ``source=None``.
    :raises ValueError: the arrays are empty, disagree in length, contain NaN/inf, or ``episode_starts`` is
        malformed (the message says how to fix it)
    :raises TypeError: an array is not numeric, or ``source`` is not a string
    """

    obs: np.ndarray
    acts: np.ndarray
    episode_starts: np.ndarray
    rews: np.ndarray | None = None
    source: str | None = None

    def __post_init__(self) -> None:
        obs = _as_numeric("obs", self.obs)
        acts = _as_numeric("acts", self.acts)
        n_pairs = len(obs)
        if n_pairs == 0:
            raise ValueError(
                f"demonstrations are empty (0 pairs): record at least one trajectory with one action; {_RECORD_HINT}"
            )
        if len(acts) != n_pairs:
            raise ValueError(
                f"obs has {n_pairs} rows but acts has {len(acts)}: every observation needs the action taken in it "
                f"(drop the final observation of each trajectory, which has no action)"
            )

        obs = obs.astype(np.int64 if obs.ndim == 1 and _is_integral(obs) else np.float32, copy=False)
        acts = acts.astype(np.int64 if _is_integral(acts) else np.float32, copy=False)
        for name, array in (("obs", obs), ("acts", acts)):
            bad = _first_bad_row(array)
            if bad is not None:
                raise ValueError(
                    f"{name} contains NaN/inf at row {bad}: remove or repair the corrupted transitions (e.g. the "
                    f"episode containing row {bad}) before using them as demonstrations"
                )

        starts = _as_numeric("episode_starts", self.episode_starts)
        if starts.shape != (n_pairs,):
            raise ValueError(
                f"episode_starts has shape {starts.shape} but must have shape ({n_pairs},), one flag per pair: "
                f"pass a 1-D boolean array that is True at the first pair of each trajectory"
            )
        if starts.dtype != np.bool_:
            if not np.isin(starts, (0, 1)).all():
                raise ValueError(
                    f"episode_starts must be boolean (or 0/1), got values {_preview(starts[~np.isin(starts, (0, 1))])}: "
                    f"pass True at the first pair of each trajectory and False elsewhere"
                )
            starts = starts.astype(np.bool_)
        if not starts[0]:
            raise ValueError(
                "episode_starts[0] is False, but the first pair always starts a trajectory: set episode_starts[0] = True "
                "(the data may have been cut in the middle of a trajectory)"
            )

        rews = self.rews
        if rews is not None:
            rews = _as_numeric("rews", rews)
            if rews.shape != (n_pairs,):
                raise ValueError(
                    f"rews has shape {rews.shape} but must have shape ({n_pairs},), one reward per pair: "
                    f"pass the reward received after each action (flatten it if it has a trailing axis)"
                )
            rews = rews.astype(np.float32, copy=False)
            bad = _first_bad_row(rews)
            if bad is not None:
                raise ValueError(f"rews contains NaN/inf at row {bad}: repair the reward of that pair or pass rews=None")
            rews = _read_only(rews)

        if self.source is not None and not isinstance(self.source, str):
            raise TypeError(f"source must be a str or None, got {type(self.source).__name__}")

        object.__setattr__(self, "obs", _read_only(obs))
        object.__setattr__(self, "acts", _read_only(acts))
        object.__setattr__(self, "episode_starts", _read_only(starts))
        object.__setattr__(self, "rews", rews)

    # ------------------------------------------------------------------ basic properties

    def __len__(self) -> int:
        return len(self.obs)

    def __repr__(self) -> str:
        obs_shape, act_shape = self.obs.shape[1:], self.acts.shape[1:]
        return (
            f"Demonstrations(n_pairs={self.n_pairs}, n_episodes={self.n_episodes}, "
            f"obs={obs_shape} {self.obs.dtype}, acts={act_shape} {self.acts.dtype}, "
            f"rews={'yes' if self.rews is not None else 'no'}, source={self.source!r})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Demonstrations):
            return NotImplemented
        if (self.rews is None) != (other.rews is None):
            return False
        pairs = [(self.obs, other.obs), (self.acts, other.acts), (self.episode_starts, other.episode_starts)]
        if self.rews is not None:
            pairs.append((self.rews, other.rews))
        return all(a.dtype == b.dtype and np.array_equal(a, b) for a, b in pairs)

    __hash__ = None  # type: ignore[assignment]  # mutable-content arrays: not hashable

    @property
    def n_pairs(self) -> int:
        """Number of state-action pairs."""
        return len(self.obs)

    @property
    def n_episodes(self) -> int:
        """Number of trajectories (True entries of ``episode_starts``)."""
        return int(np.count_nonzero(self.episode_starts))

    @property
    def obs_shape(self) -> tuple[int, ...]:
        """Shape of one observation."""
        return tuple(self.obs.shape[1:])

    @property
    def act_shape(self) -> tuple[int, ...]:
        """Shape of one action."""
        return tuple(self.acts.shape[1:])

    def _episode_bounds(self) -> np.ndarray:
        """Start index of every episode followed by ``n_pairs``."""
        return np.append(np.flatnonzero(self.episode_starts), self.n_pairs)

    def episode_lengths(self) -> np.ndarray:
        """Number of pairs in each trajectory (int64, length ``n_episodes``)."""
        return np.diff(self._episode_bounds()).astype(np.int64)

    def episode_returns(self) -> np.ndarray:
        """Undiscounted return of each trajectory (float64, length ``n_episodes``).

        Raises:
            ValueError: if the demonstrations carry no rewards.
        """
        if self.rews is None:
            raise ValueError(
                "episode returns need rewards, but these demonstrations have rews=None: load them from data that "
                "includes a 'rews' array (or the rewards of a Minari dataset)"
            )
        return np.add.reduceat(self.rews.astype(np.float64), self._episode_bounds()[:-1])

    # ------------------------------------------------------------------ loading / saving

    @classmethod
    def load(
        cls,
        source: Any,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
    ) -> Demonstrations:
        """Load demonstrations from ``source`` and, if spaces are given, check them with :meth:`check_spaces`.

        Args:
            source: one of

                - a :class:`Demonstrations` (returned as is);
                - ``"minari:<id>"`` or ``"minari:<path to a local dataset directory>"``: a Minari dataset loaded
                  from local storage (no download; run ``minari download <id>`` first). When no spaces are given,
                  the dataset's own spaces are used for the check;
                - a path (``str`` or ``os.PathLike``) to an ``.npz`` archive with the keys ``obs``, ``acts``,
                  ``episode_starts`` and optionally ``rews``; the ``.npz`` suffix may be omitted;
                - a shipped demonstration's handle, ``"<task>"`` or ``"<task>/<kind>"`` (e.g. ``"Hopper-v5"``,
                  ``"Hopper-v5/expert"``; see :mod:`sb3_softconstraint.shipped`), from any folder;
                - a mapping with those keys;
                - a trajectory object or a sequence of them, each with ``obs`` (T+1 or T rows) and ``acts``
                  (T rows) attributes and an optional ``rews`` attribute (T rows). With T+1 observations the
                  final one is dropped. Rewards are kept only if every trajectory has them.
            observation_space: space the observations must belong to (optional).
            action_space: space the actions must belong to (optional).

        Returns:
            The validated demonstrations, converted to the spaces' layout when spaces are given.

        Raises:
            FileNotFoundError: the ``.npz`` file or Minari dataset does not exist.
            ValueError: the file is not an ``.npz`` archive, a required key is missing, or the data is invalid.
            ImportError: a ``minari:`` source is used but minari is not installed.
            TypeError: ``source`` has an unsupported type.
            NotImplementedError: a space other than Box / Discrete is involved.
        """
        if isinstance(source, Demonstrations):
            demos = source
        elif isinstance(source, str) and source.startswith(_MINARI_PREFIX):
            demos, dataset_spaces = _load_minari(source[len(_MINARI_PREFIX) :])
            if observation_space is None and action_space is None:
                observation_space, action_space = dataset_spaces
        elif isinstance(source, (str, os.PathLike)):
            handle = shipped.demo_handle(source)
            if handle is None:
                demos = _load_npz(source)
            else:  # a shipped demo keeps its handle as source, so a saved model finds it on any machine
                demos = dataclasses.replace(_load_npz(shipped.resolve_demo_handle(handle)), source=handle)
        elif isinstance(source, Mapping):
            demos = cls._from_mapping(source, where="the given mapping")
        elif hasattr(source, "obs") and hasattr(source, "acts"):
            demos = cls.from_trajectories([source])
        elif isinstance(source, Sequence) and not isinstance(source, (bytes, bytearray)):
            demos = cls.from_trajectories(source)
        else:
            raise TypeError(
                f"cannot load demonstrations from a {type(source).__name__}: pass a path to an .npz file, "
                f"'minari:<dataset id>', a dict with keys {list(_REQUIRED_KEYS)} (+ optional 'rews'), a sequence of "
                f"trajectories with obs/acts attributes, or a Demonstrations"
            )
        return demos.check_spaces(observation_space, action_space)

    @classmethod
    def _from_mapping(cls, data: Mapping[str, Any], where: str, source: str | None = None) -> Demonstrations:
        keys = list(data.keys())
        missing = [key for key in _REQUIRED_KEYS if key not in data]
        if missing:
            raise ValueError(
                f"{where} is missing the key(s) {missing} (keys found: {keys}): demonstrations need "
                f"{list(_REQUIRED_KEYS)} and optionally 'rews'; write them with Demonstrations.save"
            )
        unknown = [key for key in keys if key not in NPZ_KEYS]
        if unknown:
            warnings.warn(f"ignoring unrecognised key(s) {unknown} in {where} (known keys: {list(NPZ_KEYS)})", stacklevel=3)
        return cls(
            obs=data["obs"],
            acts=data["acts"],
            episode_starts=data["episode_starts"],
            rews=data.get("rews"),
            source=source,
        )

    @classmethod
    def from_trajectories(cls, trajectories: Sequence[Any]) -> Demonstrations:
        """Build demonstrations from trajectory objects with ``obs``, ``acts`` and optional ``rews`` attributes.

        Each trajectory contributes ``len(acts)`` pairs. ``obs`` may have one more row than ``acts`` (the final
        observation, which is dropped, as in ``imitation``'s ``Trajectory``) or the same number of rows.
        Rewards are kept only if every trajectory has them; otherwise they are dropped with a warning.
        """
        if len(trajectories) == 0:
            raise ValueError(f"demonstrations are empty (no trajectories given): pass at least one trajectory; {_RECORD_HINT}")
        all_obs, all_acts, all_rews, starts = [], [], [], []
        for i, traj in enumerate(trajectories):
            if not (hasattr(traj, "obs") and hasattr(traj, "acts")):
                raise TypeError(f"trajectory {i} ({type(traj).__name__}) has no 'obs' and 'acts' attributes")
            obs = _as_numeric(f"trajectory {i} obs", traj.obs)
            acts = _as_numeric(f"trajectory {i} acts", traj.acts)
            n = len(acts)
            if n == 0:
                raise ValueError(f"trajectory {i} has no actions: remove it (a trajectory needs at least one action)")
            if len(obs) == n + 1:
                obs = obs[:-1]
            elif len(obs) != n:
                raise ValueError(
                    f"trajectory {i} has {len(obs)} observations and {n} actions: expected {n + 1} (including the "
                    f"final observation) or {n} observations"
                )
            rews = getattr(traj, "rews", None)
            if rews is not None:
                rews = np.asarray(rews)
                if rews.shape != (n,):
                    raise ValueError(f"trajectory {i} has rews of shape {rews.shape} but {n} actions: expected ({n},)")
            all_obs.append(obs)
            all_acts.append(acts)
            all_rews.append(rews)
            start = np.zeros(n, dtype=bool)
            start[0] = True
            starts.append(start)
        _check_same_layout([o.shape[1:] for o in all_obs], "observation", "trajectory")
        _check_same_layout([a.shape[1:] for a in all_acts], "action", "trajectory")
        rews = _join_rewards(all_rews, "trajectories")
        return cls(
            obs=np.concatenate(all_obs),
            acts=np.concatenate(all_acts),
            episode_starts=np.concatenate(starts),
            rews=rews,
        )

    def save(self, path: str | os.PathLike) -> Path:
        """Write the demonstrations to a compressed ``.npz`` archive that :meth:`load` reads back exactly.

        ``source`` is not written (loading sets it to the file's absolute path). ``.npz`` is appended to ``path``
        when it has another suffix or none, as numpy would do.

        Returns:
            The path of the written file.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        arrays = {"obs": self.obs, "acts": self.acts, "episode_starts": self.episode_starts}
        if self.rews is not None:
            arrays["rews"] = self.rews
        # Written beside the target and renamed over it, so a reader (another benchmark process deriving the
        # same ablation file) sees either no file or a whole one, never a half-written archive.
        partial = path.with_name(f".{path.name}.{os.getpid()}.partial")
        try:
            with open(partial, "wb") as handle:
                np.savez_compressed(handle, **arrays)
            os.replace(partial, path)
        finally:
            partial.unlink(missing_ok=True)
        return path

    # ------------------------------------------------------------------ spaces

    def check_spaces(
        self,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
    ) -> Demonstrations:
        """Check that the demonstrations fit the given spaces and return them in the spaces' layout.

        Rules (a space that is None is not checked):

        - Box observations: each observation must have the space's shape (a ``(T,)`` array is accepted for a
          space of shape ``(1,)`` and reshaped to ``(T, 1)``). Values outside the bounds are allowed, since
          observation bounds are often nominal. Stored as float32.
        - Discrete observations: ``obs`` must be ``(T,)`` whole numbers in ``[start, start + n)``; stored as int64.
        - Box actions: same shape rule as Box observations. Actions outside the bounds only raise a warning,
          because environments (and SB3) clip actions to the Box. Stored as float32.
        - Discrete actions: ``acts`` must be ``(T,)`` (``(T, 1)`` is reshaped) whole numbers in
          ``[start, start + n)``; stored as int64.

        Returns:
            ``self`` when nothing had to change, otherwise new demonstrations with the same ``source``.

        Raises:
            ValueError: shape, integrality or range mismatch (the message names both sides).
            NotImplementedError: any other kind of space (Dict, Tuple, MultiDiscrete, MultiBinary, ...).
        """
        obs, acts = self.obs, self.acts
        if observation_space is not None:
            obs = _conform(obs, observation_space, "observation")
        if action_space is not None:
            acts = _conform(acts, action_space, "action")
        if obs is self.obs and acts is self.acts:
            return self
        return dataclasses.replace(self, obs=obs, acts=acts)

    # ------------------------------------------------------------------ derived datasets

    def subsample(self, n: int, seed: int | np.random.Generator | None = None) -> Demonstrations:
        """Choose ``n`` pairs uniformly at random without replacement.

        The kept pairs stay in their original temporal order. A kept pair is marked as an episode start when it
        started an episode originally or when it does not directly follow the previously kept pair, so every
        episode of the result is a contiguous piece of an original trajectory. Rewards are kept.

        Args:
            n: number of pairs to keep, ``1 <= n <= n_pairs``.
            seed: seed or generator for the choice; the same seed gives the same subset.

        Returns:
            New demonstrations with ``source=None``.
        """
        n = _check_integer_param("n", n, minimum=1)
        if n > self.n_pairs:
            raise ValueError(
                f"cannot subsample {n} pairs from demonstrations with only {self.n_pairs} pairs: "
                f"ask for at most {self.n_pairs} or record more demonstrations"
            )
        rng = np.random.default_rng(seed)
        idx = np.sort(rng.choice(self.n_pairs, size=n, replace=False))
        return self._take(idx)

    def _take(self, idx: np.ndarray) -> Demonstrations:
        """Pairs at the sorted indices ``idx``, with episode starts wherever contiguity is broken."""
        starts = self.episode_starts[idx].copy()
        starts[1:] |= np.diff(idx) != 1
        starts[0] = True
        return Demonstrations(
            obs=self.obs[idx],
            acts=self.acts[idx],
            episode_starts=starts,
            rews=None if self.rews is None else self.rews[idx],
        )

    def mix(
        self,
        other: Demonstrations,
        ratio: float,
        seed: int | np.random.Generator | None = None,
        n_pairs: int | None = None,
    ) -> Demonstrations:
        """Mix two demonstration sets, e.g. imperfect demonstrations (``self``) with expert ones (``other``).

        The result has ``n_pairs`` pairs (default ``len(self)``): ``round(ratio * n_pairs)`` of them subsampled
        from ``other`` and the rest from ``self`` (Python's ``round``, i.e. halves go to the even number). The
        pairs from ``self`` come first, then those from ``other``, each in their original order with episode
        starts as in :meth:`subsample`. Rewards are kept only if both sets have them.

        Args:
            other: the demonstrations that make up the fraction ``ratio``.
            ratio: fraction of pairs taken from ``other``, in ``[0, 1]``.
            seed: seed or generator for both subsamples.
            n_pairs: size of the result (default ``len(self)``).

        Raises:
            ValueError: ``ratio`` outside ``[0, 1]``, a source has too few pairs, or the layouts differ.
        """
        if not isinstance(other, Demonstrations):
            raise TypeError(f"other must be Demonstrations, got {type(other).__name__}: load it with Demonstrations.load")
        if isinstance(ratio, bool) or not isinstance(ratio, numbers.Real) or not 0.0 <= float(ratio) <= 1.0:
            raise ValueError(f"ratio must be a number in [0, 1] (the fraction of pairs taken from other), got {ratio!r}")
        n_total = self.n_pairs if n_pairs is None else _check_integer_param("n_pairs", n_pairs, minimum=1)
        _check_compatible([self, other])
        n_other = round(float(ratio) * n_total)
        n_self = n_total - n_other
        for name, demos, needed in (("self", self, n_self), ("other", other, n_other)):
            if needed > demos.n_pairs:
                raise ValueError(
                    f"mixing {n_total} pairs with ratio={ratio} needs {needed} pairs from {name}, which has only "
                    f"{demos.n_pairs}: lower n_pairs or change the ratio"
                )
        rng = np.random.default_rng(seed)
        parts = [demos.subsample(needed, seed=rng) for demos, needed in ((self, n_self), (other, n_other)) if needed > 0]
        return parts[0] if len(parts) == 1 else Demonstrations.concatenate(parts)

    @classmethod
    def concatenate(cls, demos: Sequence[Demonstrations]) -> Demonstrations:
        """Join several demonstration sets end to end (each keeps its episode boundaries).

        Rewards are kept only if every set has them; otherwise they are dropped with a warning. The result has
        ``source=None``.
        """
        demos = list(demos)
        if not demos:
            raise ValueError("concatenate needs at least one Demonstrations, got none")
        for i, item in enumerate(demos):
            if not isinstance(item, Demonstrations):
                raise TypeError(f"item {i} is a {type(item).__name__}, not Demonstrations: load it with Demonstrations.load")
        _check_compatible(demos)
        return cls(
            obs=np.concatenate([d.obs for d in demos]),
            acts=np.concatenate([d.acts for d in demos]),
            episode_starts=np.concatenate([d.episode_starts for d in demos]),
            rews=_join_rewards([d.rews for d in demos], "demonstration sets"),
        )


# ---------------------------------------------------------------------- helpers


def _check_same_layout(shapes: list[tuple[int, ...]], what: str, item: str) -> None:
    for i, shape in enumerate(shapes):
        if shape != shapes[0]:
            raise ValueError(
                f"{item} {i} has {what}s of shape {shape} but {item} 0 has {shapes[0]}: all data must come from "
                f"the same environment (and wrappers)"
            )


def _check_compatible(demos: Sequence[Demonstrations]) -> None:
    _check_same_layout([d.obs_shape for d in demos], "observation", "demonstration set")
    _check_same_layout([d.act_shape for d in demos], "action", "demonstration set")
    for attr in ("obs", "acts"):
        dtypes = {getattr(d, attr).dtype for d in demos}
        if len(dtypes) > 1:
            raise ValueError(
                f"demonstration sets disagree on the {attr} dtype ({sorted(str(t) for t in dtypes)}): one holds discrete "
                f"and another continuous values; check them against the same spaces with check_spaces first"
            )


def _join_rewards(rews: list[np.ndarray | None], what: str) -> np.ndarray | None:
    have = [r is not None for r in rews]
    if all(have):
        return np.concatenate([np.asarray(r, dtype=np.float32) for r in rews])
    if any(have):
        warnings.warn(
            f"only {sum(have)} of {len(rews)} {what} have rewards: dropping all rewards (rews=None)",
            stacklevel=3,
        )
    return None


def _conform(array: np.ndarray, space: spaces.Space, what: str) -> np.ndarray:
    """Check ``array`` (one row per pair) against ``space`` and return it in the space's layout and dtype."""
    name = "obs" if what == "observation" else "acts"
    if isinstance(space, spaces.Box):
        shape = tuple(space.shape)
        if array.shape[1:] != shape:
            if array.ndim == 1 and shape == (1,):
                array = array.reshape(-1, 1)
            else:
                hint = (
                    "the demonstrations were probably recorded on another environment or with different wrappers "
                    "(e.g. frame stacking or observation flattening)"
                )
                raise ValueError(
                    f"{name} rows have shape {array.shape[1:]} but the {what} space {space} has shape {shape}: {hint}"
                )
        array = array.astype(np.float32, copy=False)
        if what == "action":
            outside = ~((array >= space.low) & (array <= space.high)).reshape(len(array), -1).all(axis=1)
            if outside.any():
                warnings.warn(
                    f"{int(outside.sum())} of {len(array)} demonstrated actions (first at row {int(np.argmax(outside))}) lie "
                    f"outside the action space bounds {space.low.min()}..{space.high.max()}; the environment will clip them",
                    stacklevel=3,
                )
        return array
    if isinstance(space, spaces.Discrete):
        if what == "action" and array.ndim == 2 and array.shape[1] == 1:
            array = array.reshape(-1)
        if array.ndim != 1:
            raise ValueError(
                f"{name} rows have shape {array.shape[1:]} but the {what} space {space} is Discrete, which needs one "
                f"integer per pair (shape ({len(array)},)): the demonstrations were probably recorded on another environment"
            )
        fractional = _non_integer_values(array)
        if len(fractional):
            raise ValueError(
                f"{name} must be whole numbers for the Discrete {what} space {space}, but contains {_preview(fractional)}: "
                f"store the index of the chosen {what}, not probabilities or continuous values"
            )
        low, high = int(space.start), int(space.start) + int(space.n)
        out_of_range = array[(array < low) | (array >= high)]
        if len(out_of_range):
            raise ValueError(
                f"{name} values {_preview(out_of_range)} are outside the Discrete {what} space {space} "
                f"(valid: {low}..{high - 1}): "
                f"the demonstrations were probably recorded on another environment"
            )
        return array.astype(np.int64)
    raise NotImplementedError(f"unsupported {what} space {space}: {_SUPPORTED_SPACES}")


def _load_npz(path: str | os.PathLike) -> Demonstrations:
    path = Path(path)
    if not path.exists() and path.suffix != ".npz" and path.with_name(path.name + ".npz").exists():
        path = path.with_name(path.name + ".npz")
    if not path.exists():
        raise FileNotFoundError(
            f"demonstration file '{path}' does not exist: check the path, name a shipped demo by its handle "
            f"('<task>' or '<task>/<kind>', tasks {shipped.shipped_tasks()}, kinds {list(shipped.DEMO_KINDS)}), "
            f"or {_RECORD_HINT}"
        )
    if path.is_dir():
        raise ValueError(
            f"'{path}' is a directory, not an .npz file: pass the .npz file, or 'minari:{path}' for a Minari dataset directory"
        )
    try:
        archive = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ValueError(
            f"'{path}' is not a readable .npz archive ({exc}): write demonstrations with Demonstrations.save, or "
            f"np.savez(path, obs=..., acts=..., episode_starts=..., rews=...)"
        ) from exc
    if not isinstance(archive, Mapping):
        raise ValueError(
            f"'{path}' holds a single array, not an .npz archive: save demonstrations with "
            f"np.savez(path, obs=..., acts=..., episode_starts=...) or Demonstrations.save"
        )
    with archive:
        data = {key: archive[key] for key in archive.files}
    return Demonstrations._from_mapping(data, where=f"'{path}'", source=str(path.resolve()))


def _load_minari(dataset: str) -> tuple[Demonstrations, tuple[spaces.Space, spaces.Space]]:
    """Read every episode of a local Minari dataset (an id or a dataset directory)."""
    try:
        import minari
    except ImportError as exc:
        raise ImportError(
            "loading 'minari:...' demonstrations requires the minari package: pip install sb3_softconstraint[minari]"
        ) from exc
    if not dataset:
        raise ValueError("empty Minari dataset name: use 'minari:<dataset id>', e.g. 'minari:mujoco/hopper/expert-v0'")
    if os.path.isdir(dataset):
        data_dir = os.path.join(dataset, "data")
        loaded = minari.MinariDataset(data_dir if os.path.isdir(data_dir) else dataset)
    else:
        try:
            loaded = minari.load_dataset(dataset)
        except FileNotFoundError as exc:
            raise FileNotFoundError(
                f"Minari dataset '{dataset}' is not available locally ({exc}): download it with "
                f"`minari download {dataset}` or check MINARI_DATASETS_PATH"
            ) from exc

    trajectories = []
    for episode in loaded.iterate_episodes():
        if isinstance(episode.observations, (dict, tuple)) or isinstance(episode.actions, (dict, tuple)):
            raise NotImplementedError(
                f"Minari dataset '{dataset}' has dict/tuple observations or actions ({loaded.observation_space}, "
                f"{loaded.action_space}): {_SUPPORTED_SPACES}"
            )
        trajectories.append(_MinariTrajectory(episode.observations, episode.actions, episode.rewards))
    if not trajectories:
        raise ValueError(f"Minari dataset '{dataset}' has no episodes: record at least one episode")
    demos = dataclasses.replace(Demonstrations.from_trajectories(trajectories), source=_MINARI_PREFIX + dataset)
    return demos, (loaded.observation_space, loaded.action_space)


@dataclasses.dataclass(frozen=True)
class _MinariTrajectory:
    obs: np.ndarray
    acts: np.ndarray
    rews: np.ndarray
