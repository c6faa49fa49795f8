"""The grid as a work queue in an Optuna study: one WAITING trial per run, claimed by workers on any machine.

A run is a trial whose user attributes hold its :class:`~sb3_softconstraint.tools.benchmark.spec.RunSpec` (``run_id``,
``algo``, ``env``, ``seed``, ``budget``, ``variant``, ``params``) and the evaluation protocol; the worker that
finishes it adds the final metrics and package versions (the keys of ``final_eval.json``), so the study alone
rebuilds the report. Nothing is sampled: no sampler (``GridSampler`` least of all, optuna#5489 and #6073) ever
decides what runs.

* **Enqueue** (:func:`enqueue`, one coordinator): a run id not yet in the study becomes a WAITING trial; run again
  with the same grid it adds nothing. Several coordinators enqueueing at once could both add a run (Optuna has no
  unique key for it): a worker that claims a copy of a run that is finished, or queued or running ahead of it in
  the queue's order (:func:`queue_position`), prunes its copy (:func:`claim`), so a run still finishes once.
* **Claim** (:meth:`Grid.claim`): one transaction moves a trial from WAITING to RUNNING with a conditional update
  (``... WHERE state = WAITING``, whose row count decides) and writes its first heartbeat, so each trial goes to one
  worker on SQLite as on PostgreSQL; runs are claimed in the order they were enqueued, a retried run at its first
  attempt's place (:func:`queue_position`). Every later change of state is conditional the same way.
* **Dead workers**: the worker beats a claimed trial's heartbeat while it trains; a RUNNING trial whose heartbeat is
  older than the grace period is failed and re-queued with the same attributes by Optuna's retry callback
  (:meth:`Grid.retry_stale`), at most ``max_retry`` times; one without a heartbeat gets one, and goes stale after
  the grace period too. A stopped worker puts its trial back (:meth:`Grid.hand_back`).
* **Complete once** (:meth:`Grid.complete`): a record whose trial was taken meanwhile goes to the run's retry.
* **Failed runs** stay FAIL with their ``error``; ``benchmark run --retry-failed`` queues them again.

Without ``--storage`` the grid lives in ``<out>/grid.db`` (SQLite), so one machine runs the same program as many.
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import optuna
from optuna.storages._rdb import models
from optuna.trial import FrozenTrial, TrialState
from sqlalchemy import func, orm, select, update

from sb3_softconstraint.tools.benchmark.spec import RunSpec

#: ``--study`` when none is given
DEFAULT_STUDY = "benchmark"
#: the single-machine grid's database, in ``--out``
LOCAL_DATABASE = "grid.db"
#: heartbeat defaults: a run of hours loses at most a few minutes to a dead worker
HEARTBEAT_INTERVAL_S, GRACE_PERIOD_S, MAX_RETRY = 20, 120, 3

#: user attributes a worker keeps about its attempt, apart from the run's record (``final_eval.json``'s keys)
BOOKKEEPING = ("protocol", "folder", "worker", "progress", "error")


def local_storage(out: str | Path) -> str:
    return f"sqlite:///{Path(out).resolve() / LOCAL_DATABASE}"


def storage_url(args: Any) -> str:
    """``--storage``, or the single-machine database in ``--out``."""
    return args.storage or local_storage(args.out)


def retry_callback_kwargs(max_retry: int) -> dict[str, Any]:
    """The stale-trial retry callback under the keyword this Optuna takes: ``heartbeat_stale_trial_callback`` with
    ``RetryHeartbeatStaleTrialCallback`` from 4.9 on (the old names are deprecated there, removed in 6), else
    ``failed_trial_callback`` with ``RetryFailedTrialCallback`` (3.6 - 4.8)."""
    if hasattr(optuna.storages, "RetryHeartbeatStaleTrialCallback"):
        return {"heartbeat_stale_trial_callback": optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=max_retry)}
    return {"failed_trial_callback": optuna.storages.RetryFailedTrialCallback(max_retry=max_retry)}


def queue_position(trial: FrozenTrial) -> tuple[int, int]:
    """Where a WAITING trial stands in the queue: the number of the run's first attempt, then its own number.

    Optuna's retry callback queues a dead worker's run again as a new, last-numbered trial and keeps the first
    attempt's number in ``system_attrs["failed_trial"]``; ordering by that number puts the retry where its run was
    enqueued, so a grid filled seeds 0-2 first still finishes them first after a machine dies or a session stops."""
    return trial.system_attrs.get("failed_trial", trial.number), trial.number


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


@dataclass(frozen=True)
class RunState:
    """Where one run of the grid stands: its deciding trial (the finished, running or waiting one, else the last
    failed one) and how many earlier attempts failed."""

    run_id: str
    state: TrialState
    trial: FrozenTrial
    failed_attempts: int


class Grid:
    """The study holding a grid's runs. ``create=True`` (the coordinator) creates the study; workers only load it, so
    Optuna's schema is never created by two processes at once (optuna#1092)."""

    def __init__(
        self,
        url: str,
        study_name: str = DEFAULT_STUDY,
        *,
        create: bool = False,
        heartbeat_interval: int = HEARTBEAT_INTERVAL_S,
        grace_period: int = GRACE_PERIOD_S,
        max_retry: int = MAX_RETRY,
    ) -> None:
        import warnings

        with warnings.catch_warnings():  # heartbeats are "experimental" in every Optuna since 2.9
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            # SQLite: a writer waits up to 30 s for another's transaction (pysqlite's default is 5) before it fails
            engine = {"connect_args": {"timeout": 30}} if url.startswith("sqlite") else None
            self.storage = optuna.storages.RDBStorage(
                url, engine_kwargs=engine, heartbeat_interval=heartbeat_interval, grace_period=grace_period,
                **retry_callback_kwargs(max_retry),
            )  # fmt: skip
        self.url, self.study_name = url, study_name
        if create:
            self.study = optuna.create_study(study_name=study_name, storage=self.storage, direction="maximize",
                                             load_if_exists=True)  # fmt: skip
        else:
            try:
                self.study = optuna.load_study(study_name=study_name, storage=self.storage)
            except KeyError as missing:
                raise SystemExit(
                    f"no study {study_name!r} in {url}: enqueue the grid first (benchmark run --storage ... --study ...)"
                ) from missing
        self.study_id = self.storage.get_study_id_from_name(study_name)

    # ------------------------------------------------------------------ reading
    def trials(self, states: Iterable[TrialState] | None = None) -> list[FrozenTrial]:
        """The study's trials that are runs of the grid (carry a ``run_id``), oldest first."""
        chosen = tuple(states) if states is not None else None
        return [trial for trial in self.storage.get_all_trials(self.study_id, deepcopy=False, states=chosen)
                if "run_id" in trial.user_attrs]  # fmt: skip

    def stale_trial_ids(self) -> set[int]:
        """The storage ids of RUNNING trials whose heartbeat is older than the grace period: their worker is gone and
        the next worker to claim will queue them again. Read only (Optuna's own test, which ``fail_stale_trials``
        uses); empty with an Optuna that lacks it."""
        try:
            return set(self.storage._get_stale_trial_ids(self.study_id))
        except AttributeError:
            return set()

    def run_states(self) -> dict[str, RunState]:
        """Each run id's state: COMPLETE if a trial finished it, else RUNNING, WAITING, else FAIL (or PRUNED)."""
        by_run: dict[str, list[FrozenTrial]] = {}
        for trial in self.trials():
            by_run.setdefault(trial.user_attrs["run_id"], []).append(trial)
        order = (TrialState.COMPLETE, TrialState.RUNNING, TrialState.WAITING, TrialState.FAIL, TrialState.PRUNED)
        states = {}
        for run_id, trials in by_run.items():
            deciding = min(trials, key=lambda trial: (order.index(trial.state), -trial.number))
            failed = sum(trial.state == TrialState.FAIL for trial in trials)
            states[run_id] = RunState(run_id, deciding.state, deciding, failed)
        return states

    def records(self) -> list[dict[str, Any]]:
        """The finished runs' records (what ``final_eval.json`` holds), by run id as ``report --out`` reads them."""
        finished = [state.trial for state in self.run_states().values() if state.state == TrialState.COMPLETE]
        return [run_record(trial) for trial in sorted(finished, key=lambda trial: trial.user_attrs["run_id"])]

    # ------------------------------------------------------------------ coordinator
    def enqueue(self, specs: list[RunSpec], protocol: dict[str, int], retry_failed: bool = False) -> list[RunSpec]:
        """Queue every spec the study does not hold yet (and, with ``retry_failed``, those whose every attempt failed);
        returns the specs queued now."""
        known = self.run_states()
        queued = []
        for spec in specs:
            state = known.get(spec.run_id)
            if state is None or (retry_failed and state.state in (TrialState.FAIL, TrialState.PRUNED)):
                self.study.enqueue_trial({}, user_attrs={**asdict(spec), "run_id": spec.run_id, "protocol": protocol})
                queued.append(spec)
        return queued

    # ------------------------------------------------------------------ workers
    def _session(self) -> orm.Session:
        return orm.Session(self.storage.engine)

    def _take(self, trial_id: int, from_state: TrialState) -> bool:
        """Move a trial from ``from_state`` to RUNNING with a fresh heartbeat in one transaction, if it is still in
        ``from_state``: the row count of the conditional update decides between processes claiming at once (SQLite
        serialises writers, PostgreSQL re-reads a row it waited for)."""
        with self._session() as session, session.begin():
            taken = session.execute(update(models.TrialModel)
                                    .where(models.TrialModel.trial_id == trial_id, models.TrialModel.state == from_state)
                                    .values(state=TrialState.RUNNING)).rowcount  # fmt: skip
            if taken != 1:
                return False
            session.get(models.TrialModel, trial_id).datetime_start = datetime.now()
            beat = session.query(models.TrialHeartbeatModel).filter_by(trial_id=trial_id).one_or_none()
            if beat is None:
                session.add(models.TrialHeartbeatModel(trial_id=trial_id))
            else:
                beat.heartbeat = func.current_timestamp()
        return True

    def _finish(self, trial_id: int, state: TrialState, value: float | None = None) -> bool:
        """Move a RUNNING trial to the finished ``state`` (with its objective ``value``) if it is still RUNNING."""
        with self._session() as session, session.begin():
            finished = session.execute(update(models.TrialModel)
                                       .where(models.TrialModel.trial_id == trial_id,
                                              models.TrialModel.state == TrialState.RUNNING)
                                       .values(state=state)).rowcount  # fmt: skip
            if finished != 1:
                return False
            session.get(models.TrialModel, trial_id).datetime_complete = datetime.now()
            if value is not None:
                stored, kind = models.TrialValueModel.value_to_stored_repr(value)
                session.add(models.TrialValueModel(trial_id=trial_id, objective=0, value=stored, value_type=kind))
        return True

    def hand_back(self, trial: FrozenTrial) -> bool:
        """Put a RUNNING trial of this worker's back in the queue at its place (its worker was stopped): WAITING
        again, without a start time or a heartbeat. False if it was no longer RUNNING."""
        with self._session() as session, session.begin():
            back = session.execute(update(models.TrialModel)
                                   .where(models.TrialModel.trial_id == trial._trial_id,
                                          models.TrialModel.state == TrialState.RUNNING)
                                   .values(state=TrialState.WAITING)).rowcount  # fmt: skip
            if back != 1:
                return False
            session.get(models.TrialModel, trial._trial_id).datetime_start = None
            session.query(models.TrialHeartbeatModel).filter_by(trial_id=trial._trial_id).delete()
            session.query(models.TrialUserAttributeModel).filter_by(trial_id=trial._trial_id, key="progress").delete()
        return True

    def _beat_heartbeatless(self) -> None:
        """Give each RUNNING trial without a heartbeat one dated now (a worker that died between the two writes of an
        older version's claim, or a trial marked RUNNING by hand): it goes stale after the grace period like any."""
        with self._session() as session, session.begin():
            silent = session.scalars(select(models.TrialModel.trial_id)
                                     .where(models.TrialModel.study_id == self.study_id,
                                            models.TrialModel.state == TrialState.RUNNING,
                                            ~models.TrialModel.heartbeats.any())).all()  # fmt: skip
            session.add_all(models.TrialHeartbeatModel(trial_id=trial_id) for trial_id in silent)

    def retry_stale(self) -> None:
        """Fail the RUNNING trials whose heartbeat stopped (their worker died) and queue them again, each once: of
        workers finding one stale at the same moment, only the one whose conditional update fails it queues it."""
        import copy

        self._beat_heartbeatless()
        callbacks = getattr(self.storage, "get_heartbeat_stale_trial_callback", None) or self.storage.get_failed_trial_callback
        callback = callbacks()
        for trial_id in self.storage._get_stale_trial_ids(self.study_id):
            if self._finish(trial_id, TrialState.FAIL) and callback is not None:
                callback(self.study, copy.deepcopy(self.storage.get_trial(trial_id)))
        if callback is None:
            return
        # Failing a stale trial and queuing its retry are two transactions: a worker killed between them leaves the
        # run FAIL without an error (every other failure records one). Queue those too; the callback keeps to
        # max_retry, and a retry queued twice is pruned by the claim.
        for state in self.run_states().values():
            if state.state == TrialState.FAIL and "error" not in state.trial.user_attrs:
                callback(self.study, copy.deepcopy(state.trial))

    def claim(self) -> FrozenTrial | None:
        """Move one WAITING run to RUNNING for this process (None when nothing waits), the first in the queue's order
        (:func:`queue_position`: a run queued again after its worker died keeps its place); duplicates are pruned."""
        waiting = self.storage.get_all_trials(self.study_id, deepcopy=False, states=(TrialState.WAITING,))
        for trial in sorted(waiting, key=queue_position):
            if not self._take(trial._trial_id, TrialState.WAITING):
                continue  # another worker's
            if "run_id" not in trial.user_attrs:  # a trial someone else enqueued into this study: not a run
                self._finish(trial._trial_id, TrialState.FAIL)
                continue
            if self._duplicate(trial):
                self.storage.set_trial_user_attr(trial._trial_id, "error", "duplicate: another trial has this run")
                self._finish(trial._trial_id, TrialState.PRUNED)
                continue
            self.storage.set_trial_user_attr(trial._trial_id, "worker", worker_name())
            return self.storage.get_trial(trial._trial_id)
        return None

    def _duplicate(self, trial: FrozenTrial) -> bool:
        run_id = trial.user_attrs["run_id"]
        # the unfinished copy first in the queue's order is the one that runs, whichever worker claims first
        for other in self.trials((TrialState.COMPLETE, TrialState.RUNNING, TrialState.WAITING)):
            same = other.number != trial.number and other.user_attrs["run_id"] == run_id
            if same and (other.state == TrialState.COMPLETE or queue_position(other) < queue_position(trial)):
                return True
        return False

    def set(self, trial: FrozenTrial, key: str, value: Any) -> None:
        self.storage.set_trial_user_attr(trial._trial_id, key, value)

    def heartbeat(self, trial: FrozenTrial) -> None:
        self.storage.record_heartbeat(trial._trial_id)

    def complete(self, trial: FrozenTrial, record: dict[str, Any]) -> bool:
        """Store a finished run's record as attributes and finish its trial, so the run is COMPLETE once.

        The trial is this worker's while it is RUNNING. If it was taken meanwhile (its heartbeat went stale), the record
        goes to the run's retry if that still waits, or back onto this trial if nothing else of the run is unfinished;
        a retry another worker is running is left to it (it finds the record in the same folder, or trains again). If
        another trial of the run is COMPLETE already, this one is pruned. Returns whether this call finished the run.
        """
        for _attempt in range(3):  # the trial can be taken between the reading and the writing: decide again
            try:
                return self._complete(trial, record)
            except optuna.exceptions.UpdateFinishedTrialError:
                continue
        return False

    def _complete(self, trial: FrozenTrial, record: dict[str, Any]) -> bool:
        siblings = [other for other in self.trials() if other.user_attrs["run_id"] == trial.user_attrs["run_id"]
                    and other.number != trial.number]  # fmt: skip
        if any(other.state == TrialState.COMPLETE for other in siblings):
            with contextlib.suppress(optuna.exceptions.UpdateFinishedTrialError):
                self.set(trial, "error", "duplicate: another trial has this run")
            self._finish(trial._trial_id, TrialState.PRUNED)
            return False
        target = self.storage.get_trial(trial._trial_id)
        if target.state != TrialState.RUNNING:
            waiting = sorted((other for other in siblings if other.state == TrialState.WAITING), key=queue_position)
            if waiting and self._take(waiting[0]._trial_id, TrialState.WAITING):
                target = waiting[0]
            elif any(other.state in (TrialState.RUNNING, TrialState.WAITING) for other in siblings):
                return False  # another worker has the run
            elif not self._take(target._trial_id, target.state):  # nothing else will finish it: reopened for the record
                return False
        for key, value in record.items():
            self.set(target, key, value)
        self.set(target, "worker", worker_name())
        return self._finish(target._trial_id, TrialState.COMPLETE, record["final_mean"])

    def fail(self, trial: FrozenTrial, error: str) -> None:
        """Record ``error`` and fail the trial, if it is still RUNNING (else its retry decides)."""
        with contextlib.suppress(optuna.exceptions.UpdateFinishedTrialError):
            self.set(trial, "error", error)
        self._finish(trial._trial_id, TrialState.FAIL)


def run_record(trial: FrozenTrial) -> dict[str, Any]:
    """A finished trial's record: its user attributes less the worker's bookkeeping."""
    return {key: value for key, value in trial.user_attrs.items() if key not in BOOKKEEPING}


def run_spec(trial: FrozenTrial) -> RunSpec:
    attrs = trial.user_attrs
    return RunSpec(attrs["algo"], attrs["env"], int(attrs["seed"]), int(attrs["budget"]), attrs["variant"],
                   dict(attrs.get("params", {})))  # fmt: skip
