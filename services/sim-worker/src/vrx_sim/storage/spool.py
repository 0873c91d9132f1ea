"""The worker's local spool and the uploader that empties it: spool -> object store -> registration.

Folders under the spool root (one spool per worker process)::

    recording/   files being written by sessions (SimSession(out_dir=spool.recording_dir))
    ready/       closed files awaiting upload and registration, each with <name>.state.json once touched
    done/        registered files, when the spool keeps them (keep_done); else they are deleted
    bad/         quarantined files, each with <name>.reason.json saying why (never deleted by the worker)

A file moves between folders by rename only, and nothing leaves ready/ before its registration succeeded. The
state file (JSON, replaced atomically) records how far an item got: its checksum and record, whether it is
uploaded and registered, its attempts and the time of the next one, so a restarted worker resumes exactly where
the last one stopped. Every step is idempotent (the upload of content already stored and the registration of a
record already registered are no-ops), so a worker killed between a step and its state write only repeats it.

``Spool.recover()`` runs at startup, before any session starts: a file left in recording/ belonged to a killed
worker. It is read with read_trajectory (which recovers every complete chunk, so at most the chunk in progress,
0.5 s at 100 Hz, is lost), moved to ready/ if it has its episode header (it registers as 'interrupted' unless its
outcome record made it to disk), or moved to bad/ with the reason if it is not a readable trajectory.

``Uploader.run_once()`` takes every ready item whose next attempt is due: sha256 (streamed), record from the file
(header and outcome; 'interrupted' without an outcome), upload, register, then done/ or deletion. A store error or
an unavailable registry leaves the item in ready/ with its attempt count and a back-off: 0.5 s doubling per
consecutive failure up to 60 s, with equal jitter (a random 50-100 % of it). A permanent error (not a
trajectory, other content at its key, its episode registered with other content) quarantines the item.
"""

from __future__ import annotations

import contextlib
import json
import logging
import random
import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from vrx_sim.errors import VrxSimError
from vrx_sim.files import FileDigest, fsync_fd, fsync_path
from vrx_sim.recording.reader import read_outline, read_trajectory
from vrx_sim.storage.layout import TRAJECTORY_SUFFIX, TrajectoryRecord
from vrx_sim.storage.registry import RegistrationConflictError, TrajectoryRegistry, UnavailableError
from vrx_sim.storage.store import (
    ObjectConflictError,
    StoreError,
    TrajectoryStore,
    file_sha256,
)

log = logging.getLogger(__name__)

RECORDING = "recording"
READY = "ready"
DONE = "done"
BAD = "bad"
STATE_SUFFIX = ".state.json"
REASON_SUFFIX = ".reason.json"
_TMP_SUFFIX = ".tmp"
STATE_VERSION = 1

BACKOFF_BASE_S = 0.5
BACKOFF_CAP_S = 60.0


class SpoolError(VrxSimError):
    """A spool operation was asked for something the spool cannot do (a file outside it, a name taken)."""


def backoff_delay(
    failures: int, rng: random.Random, base_s: float = BACKOFF_BASE_S, cap_s: float = BACKOFF_CAP_S
) -> float:
    """Seconds to wait after `failures` consecutive failures: base * 2^(failures-1), capped, equal jitter."""
    delay = min(cap_s, base_s * 2.0 ** max(failures - 1, 0))
    return delay * rng.uniform(0.5, 1.0)


@dataclass
class ItemState:
    """How far one trajectory of ready/ got. Written to <name>.state.json next to it."""

    name: str
    recovered: bool = False  # found in recording/ at startup: its worker was killed while writing it
    sha256: str | None = None
    size_bytes: int | None = None
    record: dict[str, Any] | None = None  # TrajectoryRecord.to_dict()
    uploaded: bool = False
    registered: bool = False
    newly_registered: bool | None = None  # what register answered: False if it was registered before
    attempts: int = 0  # attempts made so far
    failures: int = 0  # consecutive failed attempts (the back-off exponent); 0 after any step succeeds
    next_attempt_at: float = 0.0  # clock() time before which the item is not retried
    last_error: str = ""
    version: int = STATE_VERSION

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> ItemState:
        data = json.loads(text)
        known = {k: v for k, v in data.items() if k in cls.__dataclass_fields__}
        return cls(**known)

    @property
    def trajectory_record(self) -> TrajectoryRecord | None:
        return None if self.record is None else TrajectoryRecord.from_dict(self.record)


@dataclass(frozen=True)
class Quarantined:
    path: Path  # where the file is now, in bad/
    reason: str


@dataclass(frozen=True)
class RecoveryReport:
    recovered: list[Path] = field(default_factory=list)  # moved from recording/ to ready/
    quarantined: list[Quarantined] = field(default_factory=list)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + _TMP_SUFFIX)
    with tmp.open("w") as f:
        f.write(text)
        f.flush()
        fsync_fd(f.fileno(), tmp)
    tmp.replace(path)
    fsync_path(path.parent)


class Spool:
    """The spool folders of one worker (see the module docstring)."""

    def __init__(self, root: Path, *, keep_done: bool = False, clock: Callable[[], float] = time.time) -> None:
        self.root = Path(root)
        self.keep_done = keep_done
        self.clock = clock
        for folder in (self.recording_dir, self.ready_dir, self.done_dir, self.bad_dir):
            folder.mkdir(parents=True, exist_ok=True)

    @property
    def recording_dir(self) -> Path:
        return self.root / RECORDING

    @property
    def ready_dir(self) -> Path:
        return self.root / READY

    @property
    def done_dir(self) -> Path:
        return self.root / DONE

    @property
    def bad_dir(self) -> Path:
        return self.root / BAD

    # ---- sessions ---------------------------------------------------------------------------------------
    def recording_path(self, name: str) -> Path:
        """Where a session writes the trajectory `name` (a plain file name; '.mcap' is added if missing)."""
        if not name or Path(name).name != name or name.startswith("."):
            raise SpoolError(f"{name!r} is not a plain file name")
        if not name.endswith(TRAJECTORY_SUFFIX):
            name += TRAJECTORY_SUFFIX
        return self.recording_dir / name

    def commit(self, path: Path, digest: FileDigest | None = None) -> Path:
        """Moves a closed file (ended or aborted) from recording/ to ready/ (one atomic rename); the new path.

        `digest` is the file's (sha256, size) where its writer knows it: it goes into the item's state first, so
        the uploader need not read the file again to learn it (a stop between the two leaves a state that
        recovery drops, with the file still in recording/)."""
        path = Path(path)
        if path.resolve().parent != self.recording_dir.resolve():
            raise SpoolError(f"{path} is not in the spool's recording folder {self.recording_dir}")
        if not path.is_file():
            raise SpoolError(f"{path} does not exist")
        target = self.ready_dir / path.name
        if target.exists():
            raise SpoolError(f"{target} already exists: a trajectory of that name awaits upload")
        if digest is not None:
            self.save_state(ItemState(name=path.name, sha256=digest[0], size_bytes=digest[1]))
        path.rename(target)
        fsync_path(self.ready_dir)
        return target

    # ---- startup ----------------------------------------------------------------------------------------
    def recover(self) -> RecoveryReport:
        """Moves what a killed worker left in recording/ to ready/ or bad/; tidies ready/. Call before sessions
        start: every file in recording/ is taken for a dead writer's."""
        report = RecoveryReport()
        for path in sorted(self.recording_dir.iterdir()):
            if not path.is_file():
                continue
            if path.name.endswith(_TMP_SUFFIX):
                path.unlink()
                continue
            state, reason = self._recovered_state(path)
            if state is None:
                report.quarantined.append(Quarantined(self.quarantine(path, reason, RECORDING), reason))
                log.warning("quarantined %s: %s", path, reason)
                continue
            target = self.ready_dir / path.name
            if target.exists():
                reason = f"a file named {path.name} already awaits upload in {self.ready_dir}"
                report.quarantined.append(Quarantined(self.quarantine(path, reason, RECORDING), reason))
                continue
            path.rename(target)
            fsync_path(self.ready_dir)
            self.save_state(state)
            report.recovered.append(target)
            log.info("recovered %s from a stopped worker", target)
        for path in self.ready_dir.iterdir():
            if path.name.endswith(_TMP_SUFFIX):
                path.unlink()
            elif path.name.endswith(STATE_SUFFIX) and not (self.ready_dir / path.name[: -len(STATE_SUFFIX)]).exists():
                path.unlink()  # the state of an item finished (or quarantined) just before a stop
        return report

    @staticmethod
    def _recovered_state(path: Path) -> tuple[ItemState | None, str]:
        """The state of a file found in recording/ (checksum and record filled in), or None and why it is not a
        trajectory that can be registered."""
        if not path.name.endswith(TRAJECTORY_SUFFIX):
            return None, f"not a trajectory file name (no {TRAJECTORY_SUFFIX} suffix)"
        try:
            sha256, size = file_sha256(path)
            record = TrajectoryRecord.from_trajectory(read_trajectory(path), sha256=sha256, size_bytes=size)
        except ValueError as exc:  # TrajectoryError, or a header that makes no object key
            return None, str(exc)
        state = ItemState(name=path.name, recovered=True, sha256=sha256, size_bytes=size, record=record.to_dict())
        return state, ""

    # ---- items ------------------------------------------------------------------------------------------
    def ready_names(self) -> list[str]:
        """Trajectories awaiting upload or registration, oldest first."""
        files = [p for p in self.ready_dir.iterdir() if p.name.endswith(TRAJECTORY_SUFFIX) and p.is_file()]
        return [p.name for p in sorted(files, key=lambda p: (p.stat().st_mtime_ns, p.name))]

    def state_path(self, name: str) -> Path:
        return self.ready_dir / (name + STATE_SUFFIX)

    def load_state(self, name: str) -> ItemState:
        """The item's state; a fresh one for an item never touched (or whose state file is unreadable)."""
        path = self.state_path(name)
        try:
            return ItemState.from_json(path.read_text())
        except FileNotFoundError:
            return ItemState(name=name)
        except (ValueError, TypeError) as exc:
            log.warning("state %s is unreadable (%s): the item starts over", path, exc)
            return ItemState(name=name)

    def save_state(self, state: ItemState) -> None:
        _write_atomic(self.state_path(state.name), state.to_json())

    def finish(self, name: str) -> Path | None:
        """A registered item leaves ready/: to done/ (keep_done) or deleted. The state goes first, so a stop in
        between leaves an item that registers again as a no-op, never a state without its file."""
        state_path, path = self.state_path(name), self.ready_dir / name
        if self.keep_done:
            if state_path.exists():
                state_path.replace(self.done_dir / state_path.name)
            target = self.done_dir / name
            path.replace(target)
            fsync_path(self.ready_dir)
            return target
        state_path.unlink(missing_ok=True)
        path.unlink()
        fsync_path(self.ready_dir)
        return None

    def quarantine(self, path: Path, reason: str, source: str = READY, state: ItemState | None = None) -> Path:
        """Moves a file to bad/ with <name>.reason.json (reason, where it came from, when, its state)."""
        target = self.bad_dir / path.name
        n = 1
        while target.exists() or target.with_name(target.name + REASON_SUFFIX).exists():
            target = self.bad_dir / f"{path.stem}.{n}{path.suffix}"
            n += 1
        info = {
            "reason": reason,
            "source": source,
            "quarantined_at": self.clock(),
            "state": asdict(state) if state is not None else None,
        }
        _write_atomic(target.with_name(target.name + REASON_SUFFIX), json.dumps(info, indent=1))
        shutil.move(path, target)
        if source == READY:
            self.state_path(path.name).unlink(missing_ok=True)
        fsync_path(path.parent)
        return target


Outcome = Literal["registered", "retry", "quarantined", "waiting", "gone"]


@dataclass(frozen=True)
class ItemResult:
    name: str
    outcome: Outcome
    detail: str = ""
    record: TrajectoryRecord | None = None
    retry_in_s: float | None = None  # for 'retry' and 'waiting'


class _Permanent(Exception):
    """Internal: the item cannot succeed by retrying; quarantine it with this reason."""


class Uploader:
    """Moves ready trajectories to the object store and registers them (see the module docstring)."""

    def __init__(
        self,
        spool: Spool,
        store: TrajectoryStore,
        registry: TrajectoryRegistry,
        clock: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
        *,
        rng: random.Random | None = None,
        backoff_base_s: float = BACKOFF_BASE_S,
        backoff_cap_s: float = BACKOFF_CAP_S,
    ) -> None:
        self.spool = spool
        self.store = store
        self.registry = registry
        self.clock = clock
        self.sleep = sleep
        self.rng = rng or random.Random()
        self.backoff_base_s = backoff_base_s
        self.backoff_cap_s = backoff_cap_s

    # ---- loops ------------------------------------------------------------------------------------------
    def run_once(self) -> list[ItemResult]:
        """One pass over ready/: every item whose next attempt is due is taken as far as it goes."""
        return [self.process(name) for name in self.spool.ready_names()]

    def drain(self, deadline: float) -> list[ItemResult]:
        """Before shutdown: every ready item is tried once more, back-off or not, while clock() < deadline.
        Items not reached keep their state; whatever is left in ready/ is resumed by the next worker."""
        results = []
        for name in self.spool.ready_names():
            if self.clock() >= deadline:
                break
            results.append(self.process(name, force=True))
        return results

    def next_due(self) -> float | None:
        """clock() time of the next attempt due in ready/, None when it is empty."""
        times = [self.spool.load_state(name).next_attempt_at for name in self.spool.ready_names()]
        return min(times) if times else None

    def run(self, stop: Callable[[], bool], idle_s: float = 1.0) -> None:
        """Upload until stop() is true: a pass, then sleep until the next attempt is due (at most idle_s, which
        is also how soon a newly committed file is seen)."""
        while not stop():
            self.run_once()
            due = self.next_due()
            wait = idle_s if due is None else min(idle_s, max(due - self.clock(), 0.0))
            if wait > 0 and not stop():
                self.sleep(wait)

    # ---- one item ---------------------------------------------------------------------------------------
    def process(self, name: str, *, force: bool = False) -> ItemResult:
        path = self.spool.ready_dir / name
        if not path.is_file():
            return ItemResult(name, "gone", "no longer in ready/")
        state = self.spool.load_state(name)
        now = self.clock()
        if not force and state.next_attempt_at > now:
            return ItemResult(name, "waiting", state.last_error, retry_in_s=state.next_attempt_at - now)
        state.attempts += 1
        try:
            for _ in self._steps(path, state):
                state.failures = 0
                state.last_error = ""
                self.spool.save_state(state)
            record = state.trajectory_record
            self.spool.finish(name)
        except _Permanent as exc:
            reason = str(exc)
            state.last_error = reason
            target = self.spool.quarantine(path, reason, READY, state)
            log.error("quarantined %s as %s: %s", name, target, reason)
            return ItemResult(name, "quarantined", reason, state.trajectory_record)
        except Exception as exc:
            transient = isinstance(exc, StoreError | UnavailableError | OSError)
            if not transient:
                log.exception("unexpected error on %s; it is retried with back-off", name)
            state.failures += 1
            delay = backoff_delay(state.failures, self.rng, self.backoff_base_s, self.backoff_cap_s)
            state.next_attempt_at = self.clock() + delay
            state.last_error = f"{type(exc).__name__}: {exc}"
            self.spool.save_state(state)
            log.warning("%s: attempt %d failed (%s); next in %.2f s", name, state.attempts, state.last_error, delay)
            return ItemResult(name, "retry", state.last_error, state.trajectory_record, retry_in_s=delay)
        return ItemResult(name, "registered", "" if state.newly_registered else "already registered", record)

    def _steps(self, path: Path, state: ItemState) -> Iterator[str]:
        """The item's remaining steps, each yielded once done (the caller saves the state after each)."""
        if state.record is None or state.sha256 is None:
            if state.sha256 is not None and state.size_bytes == path.stat().st_size:
                sha256, size = state.sha256, state.size_bytes  # as its writer hashed it while writing
            else:
                sha256, size = file_sha256(path)
            try:
                # A cleanly closed file's summary holds its header and outcome (~1 ms); only a file cut short is
                # read whole (~100 ms of Python on a worker's tick-thread GIL).
                header, outcome, truncated = read_outline(path)
                fresh = TrajectoryRecord.from_parts(
                    header, outcome, truncated=truncated, sha256=sha256, size_bytes=size
                )
            except ValueError as exc:  # TrajectoryError, or a header that makes no object key
                raise _Permanent(str(exc)) from exc
            state.sha256, state.size_bytes, state.record = sha256, size, fresh.to_dict()
            yield "checksum"
        record = state.trajectory_record
        assert record is not None
        if not state.uploaded:
            try:
                self.store.upload(record.object_key, path, record.sha256)
            except ObjectConflictError as exc:
                raise _Permanent(str(exc)) from exc
            state.uploaded = True
            yield "uploaded"
        if not state.registered:
            try:
                state.newly_registered = self.registry.register(record)
            except RegistrationConflictError as exc:
                raise _Permanent(str(exc)) from exc
            state.registered = True
            yield "registered"


def iter_quarantined(spool: Spool) -> Iterator[tuple[Path, dict[str, Any]]]:
    """The files in bad/ with their reason records (for tools and the worker's status)."""
    for reason_path in sorted(spool.bad_dir.glob("*" + REASON_SUFFIX)):
        path = reason_path.with_name(reason_path.name[: -len(REASON_SUFFIX)])
        with contextlib.suppress(ValueError, OSError):
            yield path, json.loads(reason_path.read_text())
