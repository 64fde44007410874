"""
Optuna storage with heartbeats for ``-optimize --storage <RDB URL>``, so that a killed worker's trial fails.

A worker killed mid-trial (``SIGKILL``, OOM killer, lost machine) never tells the study that its trial ended:
with rl-zoo3's plain URL storage that trial stays ``RUNNING`` forever, and ``--max-total-trials`` keeps
counting it. With a heartbeat, each running trial writes a timestamp every ``heartbeat_interval`` seconds,
and any worker marks the trials whose timestamp is older than ``grace_period`` as ``FAIL`` (Optuna does this
before each new trial, and :func:`fail_stale_trials` once when a worker starts).

Only imported once rl-zoo3 (and therefore Optuna) is being imported.
"""

from __future__ import annotations

import os
import warnings

import optuna
from optuna.exceptions import ExperimentalWarning
from optuna.storages import RDBStorage

HEARTBEAT_INTERVAL_ENV = "SB3_QTOPT_ZOO_HEARTBEAT_INTERVAL"
GRACE_PERIOD_ENV = "SB3_QTOPT_ZOO_GRACE_PERIOD"
# A minute between writes costs nothing even on SQLite; a killed trial is failed after two missed beats.
DEFAULT_HEARTBEAT_INTERVAL = 60


def _positive_int_env(name: str) -> int | None:
    value = os.environ.get(name, "").strip()
    if not value:
        return None
    try:
        number = int(value)
    except ValueError:
        raise ValueError(f"{name} must be a whole number of seconds, got {value!r}") from None
    if number < 0:
        raise ValueError(f"{name} must be >= 0 seconds, got {number}")
    return number


def heartbeat_settings() -> tuple[int, int] | None:
    """
    :return: ``(heartbeat_interval, grace_period)`` in seconds, from ``SB3_QTOPT_ZOO_HEARTBEAT_INTERVAL``
        (default 60; 0 switches the heartbeat off: ``None`` is returned) and ``SB3_QTOPT_ZOO_GRACE_PERIOD``
        (default twice the interval).
    """
    interval = _positive_int_env(HEARTBEAT_INTERVAL_ENV)
    interval = DEFAULT_HEARTBEAT_INTERVAL if interval is None else interval
    if interval == 0:
        return None
    grace = _positive_int_env(GRACE_PERIOD_ENV)
    grace = 2 * interval if grace is None else grace
    if grace <= interval:
        # A live trial between two beats would be failed.
        raise ValueError(f"{GRACE_PERIOD_ENV} ({grace} s) must be longer than {HEARTBEAT_INTERVAL_ENV} ({interval} s)")
    return interval, grace


class HeartbeatRDBStorage(RDBStorage):
    """
    ``RDBStorage`` that rl-zoo3's ``hyperparameters_optimization`` accepts in place of its ``--storage`` string.

    rl-zoo3 tests ``storage.endswith(".log")`` (journal files) on the value it then passes to
    ``optuna.create_study``: this answers that test for the URL, so the storage object can go through unchanged.
    """

    def endswith(self, suffix: str | tuple[str, ...]) -> bool:
        """
        :param suffix: Suffix (or suffixes) to test the URL for.
        :return: Whether the storage URL ends with it.
        """
        return str(self.url).endswith(suffix)

    def __str__(self) -> str:
        return str(self.url)


def heartbeat_storage(url: str) -> HeartbeatRDBStorage | None:
    """
    :param url: SQLAlchemy URL given as ``--storage`` (``sqlite:///qtopt.db``, ``postgresql://...``).
    :return: A storage with heartbeat for it, or ``None`` when the heartbeat is switched off.
    """
    settings = heartbeat_settings()
    if settings is None:
        return None
    interval, grace = settings
    with warnings.catch_warnings():
        # Experimental since Optuna 2.9 and stable in use; the warning would only tell the user about our choice.
        warnings.filterwarnings(
            "ignore",
            message=r"Argument ``(heartbeat_interval|grace_period)`` is an experimental feature",
            category=ExperimentalWarning,
        )
        return HeartbeatRDBStorage(url, heartbeat_interval=interval, grace_period=grace)


def fail_stale_trials(storage: RDBStorage, study_name: str) -> list[int]:
    """
    Mark the trials of killed workers (``RUNNING`` without a heartbeat for ``grace_period``) as ``FAIL``.

    Optuna does this before each trial it starts; doing it once when a worker starts also frees the
    ``--max-total-trials`` count, which rl-zoo3 takes (``RUNNING`` trials included) before optimising.

    :param storage: Storage with heartbeat.
    :param study_name: Study to clean.
    :return: Numbers of the trials that were failed.
    """
    study = optuna.load_study(study_name=study_name, storage=storage)
    running = {trial.number for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))}
    with warnings.catch_warnings():
        # Experimental in Optuna since 2.9, and what ``study.optimize`` itself calls.
        warnings.filterwarnings("ignore", message=r".*fail_stale_trials is experimental", category=ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)
    failed = sorted(
        trial.number
        for trial in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.FAIL,))
        if trial.number in running
    )
    if failed:
        print(f"sb3-qtopt: trials {failed} of study {study_name!r} had no heartbeat (killed worker): marked FAIL")
    return failed
