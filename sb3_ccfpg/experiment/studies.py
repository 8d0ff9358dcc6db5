"""Where Optuna studies live: an embedded SQLite file by default, any Optuna RDB URL to share one.

The tuner (``tuning/search.py``) keeps its searches here and ``benchmarks/reproduce.py`` queues
its grid through the same functions. Only relational storages have Optuna's heartbeat, which
marks the trials of a killed worker as failed (and lets ``RetryFailedTrialCallback`` run them
again), so the embedded default is an SQLite file rather than a journal file.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback

#: dialects and the package that drives each (SQLAlchemy's default drivers)
DRIVERS = {"postgresql": "'psycopg[binary]'", "mysql": "PyMySQL (use mysql+pymysql://)", "sqlite": "(built in)"}


class StorageError(Exception):
    """A storage that cannot be used, said in one line."""


def storage_url(url: str | None, default_file: Path) -> str:
    """``url``, or the embedded SQLite file ``default_file`` (its folder is created)."""
    if url is None:
        default_file.parent.mkdir(parents=True, exist_ok=True)
        return f"sqlite:///{default_file}"
    return url


def shown(url: str) -> str:
    """The URL without its password, for messages."""
    from sqlalchemy.engine import make_url

    try:
        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return url


def check_url(url: str) -> None:
    """Refuse, before anything is written, a URL SQLAlchemy cannot read or has no driver for."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError, NoSuchModuleError

    try:
        parsed = make_url(url)
    except ArgumentError:
        raise StorageError(
            f"--storage {url!r} is not a database URL; expected e.g. postgresql://user@host/db or sqlite:///file.db"
        ) from None
    try:
        parsed.get_dialect().import_dbapi()
    except NoSuchModuleError:
        raise StorageError(
            f"--storage: unknown database kind {parsed.drivername!r}; expected one of {list(DRIVERS)}"
        ) from None
    except ImportError as error:
        hint = DRIVERS.get(parsed.get_backend_name(), "its SQLAlchemy driver")
        raise StorageError(f"--storage {shown(url)}: no driver ({error}); pip install {hint}") from None


def open_storage(url: str, heartbeat: int = 60, max_retry: int = 3) -> RDBStorage:
    """A heartbeat-enabled storage at ``url``.

    :param heartbeat: seconds between a running trial's heartbeats; a trial silent for twice as
        long is marked failed by the next worker and queued again (at most ``max_retry`` times)
    """
    from sqlalchemy.exc import SQLAlchemyError

    check_url(url)
    if url.startswith("sqlite"):  # wait out another worker's write; transactions begun by us (below)
        engine_kwargs: dict[str, Any] = {"connect_args": {"timeout": 60, "isolation_level": None}}
    else:  # a firewalled host fails in seconds instead of hanging
        engine_kwargs = {"pool_pre_ping": True, "connect_args": {"connect_timeout": 10}}
    for attempt in range(5):
        try:
            storage = RDBStorage(
                url,
                engine_kwargs=engine_kwargs,
                heartbeat_interval=heartbeat,
                grace_period=2 * heartbeat,
                heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=max_retry),
            )
            if url.startswith("sqlite"):
                _lock_on_begin(storage)
            return storage
        except (SQLAlchemyError, RuntimeError) as error:  # RuntimeError: a schema of another Optuna version
            reason = str(getattr(error, "orig", None) or error).strip().splitlines()[0]
            if attempt < 4 and _creating_tables_concurrently(reason):
                time.sleep(0.5 + attempt)  # another worker is creating the tables of a new storage
                continue
            raise StorageError(
                f"cannot reach storage {shown(url)} ({reason}); check the host, port, user and that the database exists"
            ) from None
    raise AssertionError("unreachable")


def _lock_on_begin(storage: RDBStorage) -> None:
    """Every transaction takes SQLite's write lock when it begins (SQLAlchemy's recipe for pysqlite).

    Optuna claims a waiting trial by reading its state and then writing RUNNING, relying on
    ``SELECT ... FOR UPDATE``, which SQLite ignores: two workers could both read WAITING and both
    run the trial (optuna/optuna#4621). Begun ``IMMEDIATE``, the second waits for the first's
    commit and reads RUNNING. Server databases lock the row and need nothing of this.
    """
    from sqlalchemy import event

    event.listen(storage.engine, "begin", lambda connection: connection.exec_driver_sql("BEGIN IMMEDIATE"))


def _creating_tables_concurrently(reason: str) -> bool:
    return any(sign in reason.lower() for sign in ("unique constraint", "already exists", "duplicate", "locked"))


def open_study(
    storage: RDBStorage,
    name: str,
    attrs: dict[str, Any],
    sampler: optuna.samplers.BaseSampler | None = None,
    pruner: optuna.pruners.BasePruner | None = None,
) -> optuna.Study:
    """Create the maximising study ``name`` or join it; refuse one made for something else.

    :param attrs: what the study is about (task, budget, space, ...): stored by the worker that
        creates it and compared by every worker that joins, so that no trial mixes two setups
    """
    existing = {s.study_name: s for s in optuna.get_all_study_summaries(storage, include_best_trial=False)}
    if name in existing:
        summary = existing[name]
        if summary.directions != [optuna.study.StudyDirection.MAXIMIZE]:
            directions = [d.name.lower() for d in summary.directions]
            raise StorageError(
                f"study {name!r} exists in {shown(storage.url)} with direction {directions}, "
                "but returns are maximised; pick another --study-name"
            )
        stored = _settled_attrs(storage, name, attrs, summary.user_attrs, being_made=summary.n_trials == 0)
        differ = {k: (stored[k], v) for k, v in attrs.items() if k in stored and stored[k] != v}
        if differ:
            details = "; ".join(f"{k}: study has {old!r}, this command {new!r}" for k, (old, new) in differ.items())
            raise StorageError(f"study {name!r} was made for other settings ({details}); pick another --study-name")
    study = optuna.create_study(
        storage=storage, study_name=name, direction="maximize", load_if_exists=True, sampler=sampler, pruner=pruner
    )
    if name not in existing:
        for key, value in attrs.items():
            study.set_user_attr(key, value)
    return study


def _settled_attrs(
    storage: RDBStorage, name: str, attrs: dict[str, Any], stored: dict[str, Any], being_made: bool
) -> dict[str, Any]:
    """The settings of study ``name``, once the worker that created it has written them all.

    :param being_made: whether the study may still be in its creator's hands: one that holds trials
        is not (its creator writes every setting before its first trial), so it is judged at once
    """
    for _ in range(30 if being_made else 0):
        if set(attrs) <= set(stored):
            break
        time.sleep(1)
        stored = optuna.load_study(study_name=name, storage=storage).user_attrs
    if set(attrs) <= set(stored):
        return stored
    missing = sorted(set(attrs) - set(stored))
    raise StorageError(f"study {name!r} has no {missing} settings: not made by this command; pick another --study-name")
