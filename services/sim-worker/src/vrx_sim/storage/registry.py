"""Registration of uploaded trajectories: the interface the API will implement over HTTP, and a SQLite default.

``TrajectoryRegistry.register`` is idempotent by content hash: registering the same record again (a retry after a
lost reply, a resumed worker) answers False and changes nothing. An episode id that comes back with another
sha256, or a sha256 under another episode id, is a ``RegistrationConflictError`` (never retried: a person must
look). A registry that cannot be reached raises ``UnavailableError``; the uploader retries those with back-off.
An HTTP implementation maps connection errors, timeouts and 5xx replies to UnavailableError and 409 to
RegistrationConflictError.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import fields
from pathlib import Path
from typing import Protocol, runtime_checkable

from vrx_sim.errors import VrxSimError
from vrx_sim.storage.layout import TrajectoryRecord


class RegistryError(VrxSimError):
    """Root of the registration errors."""


class UnavailableError(RegistryError):
    """The registry is down or unreachable: try again later."""


class RegistrationConflictError(RegistryError):
    """The episode id is registered with other content (or the content under another episode id)."""

    def __init__(self, message: str, episode_id: str, sha256: str) -> None:
        super().__init__(message)
        self.episode_id = episode_id
        self.sha256 = sha256


@runtime_checkable
class TrajectoryRegistry(Protocol):
    def register(self, record: TrajectoryRecord) -> bool:
        """True if the trajectory is new, False if it was already registered with the same sha256.

        Raises RegistrationConflictError for the same episode id with another sha256, UnavailableError when the
        registry cannot be reached.
        """
        ...


_FIELDS = [f.name for f in fields(TrajectoryRecord)]
_SQL_TYPES = {"int": "INTEGER", "float": "REAL", "bool": "INTEGER", "str": "TEXT"}
_BOOLS = {f.name for f in fields(TrajectoryRecord) if f.type in ("bool", bool)}


def _column(name: str, type_name: str) -> str:
    constraint = {"episode_id": " PRIMARY KEY", "sha256": " UNIQUE"}.get(name, "")
    return f"{name} {_SQL_TYPES[type_name]} NOT NULL{constraint}"


_SCHEMA = (
    "CREATE TABLE IF NOT EXISTS trajectories ("
    + ", ".join(_column(f.name, str(f.type)) for f in fields(TrajectoryRecord))
    + ", registered_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')))"
)


class LocalRegistry:
    """The embedded registry: a SQLite file (one table, unique episode id and sha256). Safe across processes."""

    def __init__(self, path: Path, timeout_s: float = 30.0) -> None:
        self.path = Path(path)
        self.timeout_s = timeout_s
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._connect() as db:
            db.execute("PRAGMA journal_mode=WAL")
            db.execute(_SCHEMA)

    @contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        try:
            db = sqlite3.connect(self.path, timeout=self.timeout_s, isolation_level=None)
        except sqlite3.Error as exc:
            raise UnavailableError(f"registry {self.path}: {exc}") from exc
        try:
            yield db
        except sqlite3.OperationalError as exc:  # locked past the timeout, disk full, unreadable
            raise UnavailableError(f"registry {self.path}: {exc}") from exc
        finally:
            db.close()

    def register(self, record: TrajectoryRecord) -> bool:
        with self._connect() as db:
            db.execute("BEGIN IMMEDIATE")
            try:
                rows = db.execute(
                    "SELECT episode_id, sha256 FROM trajectories WHERE episode_id = ? OR sha256 = ?",
                    (record.episode_id, record.sha256),
                ).fetchall()
                for episode_id, sha256 in rows:
                    if episode_id == record.episode_id and sha256 == record.sha256:
                        return False
                    if episode_id == record.episode_id:
                        raise RegistrationConflictError(
                            f"episode {record.episode_id} is registered with sha256 {sha256}, not {record.sha256}",
                            record.episode_id,
                            record.sha256,
                        )
                    raise RegistrationConflictError(
                        f"content {record.sha256} is registered as episode {episode_id}, not {record.episode_id}",
                        record.episode_id,
                        record.sha256,
                    )
                values = [getattr(record, name) for name in _FIELDS]
                db.execute(
                    f"INSERT INTO trajectories ({', '.join(_FIELDS)}) VALUES ({', '.join('?' * len(_FIELDS))})",
                    values,
                )
                db.execute("COMMIT")
                return True
            finally:
                if db.in_transaction:
                    db.execute("ROLLBACK")

    def get(self, episode_id: str) -> TrajectoryRecord | None:
        with self._connect() as db:
            row = db.execute(
                f"SELECT {', '.join(_FIELDS)} FROM trajectories WHERE episode_id = ?", (episode_id,)
            ).fetchone()
        return None if row is None else self._record(row)

    def records(self) -> list[TrajectoryRecord]:
        with self._connect() as db:
            rows = db.execute(f"SELECT {', '.join(_FIELDS)} FROM trajectories ORDER BY registered_at").fetchall()
        return [self._record(row) for row in rows]

    def __len__(self) -> int:
        with self._connect() as db:
            (n,) = db.execute("SELECT COUNT(*) FROM trajectories").fetchone()
        return int(n)

    @staticmethod
    def _record(row: tuple[object, ...]) -> TrajectoryRecord:
        data = dict(zip(_FIELDS, row, strict=True))
        for name in _BOOLS:
            data[name] = bool(data[name])
        return TrajectoryRecord.from_dict(data)
