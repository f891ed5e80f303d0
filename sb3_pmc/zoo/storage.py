"""Optuna storages for studies shared by several workers: a URL checked and opened with
heartbeats and retries of dead workers' trials (:func:`make_storage`), and a URL's password
kept out of messages and files (:func:`redacted_url`, :func:`redact_argv`).

On SQLite every transaction starts with ``BEGIN IMMEDIATE`` (:func:`serialise_sqlite`):
pysqlite opens a transaction only at the first write, so two workers' ``study.ask()`` both
read a waiting trial as waiting and both take it (the row lock Optuna asks for,
``SELECT ... FOR UPDATE``, does not exist in SQLite). PostgreSQL locks the row itself.

Used by ``python -m sb3_pmc.train --optimize`` (:mod:`sb3_pmc.zoo.optimize`) and
``python -m sb3_pmc.reproduce --storage`` (:mod:`sb3_pmc.paper.table3_queue`).
"""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any


class StorageError(ValueError):
    """A storage URL that is not one, or a database that cannot be reached (one line)."""


def redacted_url(url: str) -> str:
    """``url`` without its password (for messages)."""
    try:
        from sqlalchemy.engine import make_url

        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return url


def redact_argv(argv: Sequence[str]) -> list[str]:
    """``argv`` with the password of a ``--storage`` URL hidden (for files and messages)."""
    out = list(argv)
    for i, arg in enumerate(out):
        if arg == "--storage" and i + 1 < len(out):
            out[i + 1] = redacted_url(out[i + 1])
        elif arg.startswith("--storage="):
            out[i] = "--storage=" + redacted_url(arg.split("=", 1)[1])
    return out


def make_storage(url: str, heartbeat_interval: int = 60, grace_period: int | None = None, max_retry: int = 3):
    """An Optuna ``RDBStorage`` on ``url`` with heartbeats and retries of dead trials.

    :param url: any SQLAlchemy URL (``sqlite:///path.db``, ``postgresql://user:pw@host/db``).
    :param heartbeat_interval: seconds between a running trial's heartbeats.
    :param grace_period: seconds without one before the trial is failed (default 2 x interval).
    :param max_retry: how often a trial whose worker died is retried (Optuna's
        ``RetryHeartbeatStaleTrialCallback``, formerly ``RetryFailedTrialCallback``).
    :raises StorageError: not a database URL, a missing driver, or no connection (one line).
    """
    import optuna
    import sqlalchemy.exc
    from sqlalchemy.engine import make_url

    try:
        parsed = make_url(url)
    except sqlalchemy.exc.ArgumentError:
        raise StorageError(
            f"--storage {url!r}: not a database URL (e.g. sqlite:///logs/optuna.db, "
            "postgresql://user:password@host:5432/db)"
        ) from None
    engine_kwargs: dict[str, Any] = {}
    if parsed.get_backend_name() == "sqlite":
        if parsed.database and parsed.database != ":memory:":
            folder = Path(parsed.database).expanduser().parent
            try:
                folder.mkdir(parents=True, exist_ok=True)
            except OSError as err:  # e.g. sqlite:////proc/x/o.db
                raise StorageError(
                    f"--storage {redacted_url(url)}: cannot create the database's folder {folder} "
                    f"({err.strerror or err})"
                ) from None
        # workers share one file: wait for its lock instead of failing at once
        engine_kwargs["connect_args"] = {"timeout": 60}
    elif parsed.get_backend_name() == "postgresql":
        engine_kwargs["connect_args"] = {"connect_timeout": 10}
        engine_kwargs["pool_pre_ping"] = True
    for attempt in range(5):
        try:
            with warnings.catch_warnings():  # heartbeats and their retry callback are "experimental"
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                storage = optuna.storages.RDBStorage(
                    url,
                    engine_kwargs=engine_kwargs,
                    heartbeat_interval=heartbeat_interval,
                    grace_period=grace_period,
                    # RetryFailedTrialCallback's successor (deprecated in Optuna 4.9)
                    heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(
                        max_retry=max_retry
                    ),
                )
            if parsed.get_backend_name() == "sqlite":
                serialise_sqlite(storage.engine)
            return storage
        except ImportError as err:  # the driver (psycopg for postgresql://) is not installed
            raise StorageError(
                f"--storage {redacted_url(url)}: its database driver is not installed ({err})"
            ) from None
        except (sqlalchemy.exc.SQLAlchemyError, ValueError) as err:
            message = str(getattr(err, "orig", None) or err)
            # two workers that start together on a new database both create its tables: the
            # second one's CREATE fails; the tables exist then, so open it again
            racing = ("already exists", "duplicate key", "unique constraint")
            if attempt < 4 and any(r in message.lower() for r in racing):
                time.sleep(0.5 * (attempt + 1))
                continue
            first = message.strip().splitlines()
            raise StorageError(
                f"--storage {redacted_url(url)}: cannot open the database "
                f"({first[0] if first else type(err).__name__})"
            ) from None
    raise AssertionError("unreachable")  # pragma: no cover


def serialise_sqlite(engine: Any) -> None:
    """Make every transaction on the SQLite ``engine`` take the database's write lock at its
    start (``BEGIN IMMEDIATE``), so a read-then-write such as taking a waiting trial is atomic
    across workers (SQLAlchemy's recipe for pysqlite's deferred transactions).

    :param engine: a SQLAlchemy engine on a ``sqlite://`` URL (its pooled connections are
        closed, so every later one is opened with the rule).
    """
    from sqlalchemy import event

    @event.listens_for(engine, "connect")
    def _no_driver_transactions(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None  # SQLAlchemy's "begin" below opens them

    @event.listens_for(engine, "begin")
    def _begin_immediate(connection: Any) -> None:
        connection.exec_driver_sql("BEGIN IMMEDIATE")

    engine.dispose()


@contextlib.contextmanager
def quiet_heartbeats() -> Iterator[None]:
    """Silence Optuna's warnings about what the workers here do on purpose: heartbeats and
    stale-trial checks ("experimental"), and ``ask`` on a storage with heartbeats (whose
    heartbeat thread :func:`_run_told` runs itself)."""
    import optuna

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used")
        yield


def heartbeat_seconds(storage: Any) -> int | None:
    """The storage's heartbeat interval (``None``: no heartbeats, e.g. in-memory)."""
    get = getattr(storage, "get_heartbeat_interval", None)
    return get() if get is not None else None
