"""Spool -> object store -> registration, with trajectories written by the real recorder.

The registries and stores that fail on purpose are test doubles of interfaces this package owns
(TrajectoryRegistry, TrajectoryStore); everything else is the shipped code on real files.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import pytest

from vrx_sim.collect import collect, scripted_operator
from vrx_sim.recording import read_trajectory
from vrx_sim.recording import reader as reader_module
from vrx_sim.session import SimSession
from vrx_sim.storage import (
    LocalRegistry,
    ObjectConflictError,
    RegistrationConflictError,
    Spool,
    SpoolError,
    StoreUnavailableError,
    TrajectoryRecord,
    TrajectoryRegistry,
    TrajectoryStore,
    UnavailableError,
    Uploader,
    UploadResult,
    backoff_delay,
    checksum_sidecar_key,
    default_store_url,
    layout,
    open_store,
    trajectory_key,
)
from vrx_sim.storage import spool as spool_module
from vrx_sim.storage import store as store_module
from vrx_sim.storage.spool import iter_quarantined
from vrx_sim.world import shared_world

# ---- recorded episodes (shared by the module: ~3.5 MB each, about 1-2 s to record) ----------------------------


@dataclass(frozen=True)
class Episodes:
    complete: list[Path]  # two push episodes that ran to their outcome
    aborted: Path  # 150 ticks, then SimSession.abort(): no outcome, no footer


def record_aborted(out_dir: Path, ticks: int = 150, seed: int = 7) -> Path:
    session = SimSession(shared_world("panda", "push"), operator_id="op-7", out_dir=out_dir, campaign_id="campaign-1")
    session.start_episode(seed)
    operator = scripted_operator(session, seed)
    dt = 1.0 / session.world.physics.tick_hz
    for _ in range(ticks):
        if (msg := operator.act(session.tick_count * dt)) is not None:
            session.offer_input(msg)
        assert not session.tick().done
    session.abort()
    assert session.path is not None
    return session.path


@pytest.fixture(scope="module")
def episodes(tmp_path_factory: pytest.TempPathFactory) -> Episodes:
    out = tmp_path_factory.mktemp("episodes")
    runs = list(collect("push", "controller", 2, 0, out))
    paths = [r.path for r in runs]
    assert all(p is not None for p in paths)
    return Episodes([p for p in paths if p is not None], record_aborted(out))


class FakeClock:
    """clock() and sleep() for the uploader: sleeping advances the clock, and every sleep is recorded."""

    def __init__(self, now: float = 1_000_000.0) -> None:
        self.now = now
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds


@dataclass
class FlakyRegistry:
    """A registry that is down for its first `failures` calls, then answers through `inner`."""

    inner: TrajectoryRegistry
    failures: int
    calls: int = 0

    def register(self, record: TrajectoryRecord) -> bool:
        self.calls += 1
        if self.calls <= self.failures:
            raise UnavailableError(f"registry down (call {self.calls})")
        return self.inner.register(record)


@dataclass
class DownRegistry:
    calls: int = 0

    def register(self, record: TrajectoryRecord) -> bool:
        self.calls += 1
        raise UnavailableError("registry down")


class FlakyStore(TrajectoryStore):
    """A store whose first `failures` uploads fail as an unreachable store does; counts the uploads asked for."""

    def __init__(self, url: str, failures: int) -> None:
        inner = TrajectoryStore.from_url(url)
        super().__init__(inner.store, url=url)
        self.failures = failures
        self.uploads = 0

    def upload(self, key: str, path: Path, sha256: str | None = None) -> UploadResult:
        self.uploads += 1
        if self.uploads <= self.failures:
            raise StoreUnavailableError(f"connection refused (upload {self.uploads})")
        return super().upload(key, path, sha256)


@dataclass
class Rig:
    spool: Spool
    store: TrajectoryStore
    registry: LocalRegistry
    clock: FakeClock = field(default_factory=FakeClock)
    objects: Path | None = None

    def uploader(self, registry: TrajectoryRegistry | None = None, **kw: object) -> Uploader:
        return Uploader(
            self.spool,
            self.store,
            registry or self.registry,
            self.clock,
            self.clock.sleep,
            rng=random.Random(1),
            **kw,  # type: ignore[arg-type]
        )


@pytest.fixture
def rig(tmp_path: Path) -> Rig:
    objects = tmp_path / "objects"
    return Rig(
        Spool(tmp_path / "spool"),
        TrajectoryStore.from_url(objects.as_uri()),
        LocalRegistry(tmp_path / "registry.sqlite"),
        objects=objects,
    )


def stage(spool: Spool, src: Path) -> Path:
    """As a session does: the file is written into recording/, then committed to ready/."""
    dst = spool.recording_path(src.name)
    shutil.copyfile(src, dst)
    return spool.commit(dst)


def sha256_of(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ---- round trip ---------------------------------------------------------------------------------------------


def test_commit_upload_register_round_trip_into_a_folder_store(rig: Rig, episodes: Episodes) -> None:
    complete, aborted = episodes.complete[0], episodes.aborted
    for src in (complete, aborted):
        ready = stage(rig.spool, src)
        assert ready.parent == rig.spool.ready_dir and not (rig.spool.recording_dir / src.name).exists()
    results = rig.uploader().run_once()
    assert sorted(r.outcome for r in results) == ["registered", "registered"]
    assert rig.spool.ready_names() == [] and list(rig.spool.done_dir.iterdir()) == []  # keep_done=False
    assert len(rig.registry) == 2

    traj = read_trajectory(complete)
    assert traj.outcome is not None
    h = traj.header
    rec = rig.registry.get(h.episode_id)
    key = f"trajectories/default/push/{h.episode_id}.mcap"
    assert rec == TrajectoryRecord(
        episode_id=h.episode_id,
        campaign_id="",
        operator_id="scripted-controller",
        robot="panda",
        task="push",
        seed=0,
        control_mode="controller",
        status=traj.outcome.status,
        reason=traj.outcome.reason,
        ticks=traj.outcome.ticks,
        duration_s=traj.outcome.duration_s,
        success=traj.outcome.success,
        grasped=traj.outcome.grasped,
        sha256=sha256_of(complete),
        size_bytes=complete.stat().st_size,
        object_key=key,
        truncated=False,
    )
    assert rec.status == "succeeded" and rec.success
    # The object is the file, byte for byte, in the folder, with its checksum in a sha256sum sidecar.
    assert rig.store.read(key) == complete.read_bytes()
    assert rig.objects is not None
    assert (rig.objects / key).read_bytes() == complete.read_bytes()
    assert (rig.objects / checksum_sidecar_key(key)).read_text() == f"{rec.sha256}  {h.episode_id}.mcap\n"
    assert rig.store.recorded_sha256(key) == rec.sha256

    interrupted = read_trajectory(aborted)
    rec2 = rig.registry.get(interrupted.header.episode_id)
    assert rec2 is not None
    assert rec2.status == "interrupted" and rec2.interrupted and rec2.truncated
    assert rec2.campaign_id == "campaign-1" and rec2.operator_id == "op-7" and rec2.seed == 7
    assert rec2.ticks == 150 == len(interrupted) - 1 and rec2.duration_s == pytest.approx(1.5)
    assert not rec2.success and not rec2.grasped
    assert rec2.object_key == f"trajectories/campaign-1/push/{interrupted.header.episode_id}.mcap"
    assert rig.store.read(rec2.object_key) == aborted.read_bytes()


def test_keep_done_keeps_registered_files_and_their_state(tmp_path: Path, episodes: Episodes) -> None:
    spool = Spool(tmp_path / "spool", keep_done=True)
    rig = Rig(spool, TrajectoryStore.from_url("memory://"), LocalRegistry(tmp_path / "r.sqlite"))
    stage(spool, episodes.aborted)
    [result] = rig.uploader().run_once()
    assert result.outcome == "registered" and result.record is not None and result.record.interrupted
    kept = spool.done_dir / episodes.aborted.name
    assert kept.read_bytes() == episodes.aborted.read_bytes()
    state = json.loads((spool.done_dir / (kept.name + ".state.json")).read_text())
    assert state["uploaded"] and state["registered"] and state["attempts"] == 1


def test_memory_store_keeps_the_checksum_as_an_object_attribute(episodes: Episodes) -> None:
    import obstore as obs

    store = TrajectoryStore.from_url("memory://")
    assert store.checksum_in_attributes and store.verify_content
    src = episodes.complete[0]
    key = trajectory_key("", "push", "abc")
    result = store.upload(key, src)
    assert result == UploadResult(key, sha256_of(src), src.stat().st_size, created=True)
    got = obs.get(store.store, key)
    assert got.attributes[layout.CHECKSUM_ATTRIBUTE] == result.sha256
    assert not store.exists(checksum_sidecar_key(key))  # no sidecar where attributes hold the checksum
    assert store.upload(key, src).created is False  # the same content again: a no-op success


def test_store_urls(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from obstore.store import LocalStore, MemoryStore, S3Store

    folder = tmp_path / "a" / "b"
    local = open_store(folder.as_uri())
    assert isinstance(local, LocalStore) and folder.is_dir()  # created if missing
    assert default_store_url(tmp_path) == (tmp_path.resolve() / "objects").as_uri()
    assert isinstance(open_store("memory://"), MemoryStore)
    for var in ("AWS_ENDPOINT_URL_S3", "AWS_ENDPOINT_URL", "AWS_ENDPOINT"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", "minio")
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "minio-secret")
    monkeypatch.setenv("AWS_REGION", "eu-west-1")
    monkeypatch.setenv("AWS_ENDPOINT_URL", "http://127.0.0.1:9000")
    s3 = open_store("s3://vrx-data/prod/v1")  # only constructed: no request is made
    assert isinstance(s3, S3Store) and s3.prefix == "prod/v1"
    assert s3.config["bucket"] == "vrx-data"  # credentials and region stay with the environment, read by obstore
    assert s3.client_options is not None and str(s3.client_options["allow_http"]).lower() == "true"
    assert str(s3.config.get("checksum_algorithm", "")).lower() == "sha256"
    assert TrajectoryStore(s3).checksum_in_attributes and not TrajectoryStore(s3).verify_content
    for bad, message in [
        ("file://relative/path", "not host"),
        ("gs://bucket", "unsupported scheme"),
        ("s3:///prefix", "names no bucket"),
    ]:
        with pytest.raises(ValueError, match=message):
            open_store(bad)


# ---- idempotency and conflicts ------------------------------------------------------------------------------


def test_uploading_and_registering_twice_is_one_object_and_one_row(rig: Rig, episodes: Episodes) -> None:
    import obstore as obs

    src = episodes.complete[0]
    stage(rig.spool, src)
    [first] = rig.uploader().run_once()
    assert first.outcome == "registered" and first.detail == ""
    stage(rig.spool, src)  # the same file once more (a worker that committed it twice)
    [second] = rig.uploader().run_once()
    assert second.outcome == "registered" and second.detail == "already registered"
    assert first.record == second.record and first.record is not None
    keys = sorted(m["path"] for batch in obs.list(rig.store.store) for m in batch)
    assert keys == [first.record.object_key, checksum_sidecar_key(first.record.object_key)]
    assert len(rig.registry) == 1
    assert rig.registry.register(first.record) is False  # the API's answer to a retried registration
    assert rig.store.upload(first.record.object_key, src).created is False


def test_registry_refuses_an_episode_with_other_content(tmp_path: Path) -> None:
    registry = LocalRegistry(tmp_path / "registry.sqlite")
    assert isinstance(registry, TrajectoryRegistry)
    rec = TrajectoryRecord(
        episode_id="e1",
        campaign_id="",
        operator_id="op",
        robot="panda",
        task="push",
        seed=3,
        control_mode="controller",
        status="failed",
        reason="time limit",
        ticks=10,
        duration_s=0.1,
        success=False,
        grasped=False,
        sha256="a" * 64,
        size_bytes=100,
        object_key=trajectory_key("", "push", "e1"),
        truncated=False,
    )
    assert registry.register(rec) is True
    assert registry.register(rec) is False
    with pytest.raises(RegistrationConflictError, match=r"episode e1 is registered with sha256 a{64}") as exc:
        registry.register(replace(rec, sha256="b" * 64))
    assert exc.value.episode_id == "e1"
    with pytest.raises(RegistrationConflictError, match="registered as episode e1"):
        registry.register(replace(rec, episode_id="e2"))
    assert LocalRegistry(registry.path).records() == [rec]  # reopened: the file holds the one row
    with pytest.raises(ValueError, match="status 'lost'"):
        replace(rec, status="lost")


def test_the_same_key_with_other_content_is_refused(rig: Rig, episodes: Episodes) -> None:
    a, b = episodes.complete
    key = trajectory_key("c", "push", "same-episode")
    assert rig.store.upload(key, a).created
    with pytest.raises(
        ObjectConflictError, match=re.escape(f"object '{key}' already exists with other content")
    ) as exc:
        rig.store.upload(key, b)
    assert exc.value.key == key and exc.value.found_sha256 == sha256_of(a)
    assert rig.store.read(key) == a.read_bytes()  # never overwritten
    # Through the uploader: the item is quarantined with the reason, kept, and not registered.
    traj = read_trajectory(b)
    taken = trajectory_key("", "push", traj.header.episode_id)
    rig.store.upload(taken, a)
    stage(rig.spool, b)
    [result] = rig.uploader().run_once()
    assert result.outcome == "quarantined" and taken in result.detail
    assert len(rig.registry) == 0 and rig.spool.ready_names() == []
    [(path, info)] = list(iter_quarantined(rig.spool))
    assert path.read_bytes() == b.read_bytes() and taken in info["reason"] and info["source"] == "ready"
    assert info["state"]["uploaded"] is False
    assert rig.store.read(taken) == a.read_bytes()


def test_an_object_whose_sidecar_was_lost_is_completed_not_refused(rig: Rig, episodes: Episodes) -> None:
    """A worker stopped between the object and its sidecar: the retry finds the same content and adds it."""
    import obstore as obs

    src = episodes.complete[0]
    key = trajectory_key("", "push", "e-sidecar")
    obs.put(rig.store.store, key, src)
    assert rig.store.recorded_sha256(key) is None
    assert rig.store.upload(key, src).created is False
    assert rig.store.recorded_sha256(key) == sha256_of(src)


# ---- failures, back-off, restart ----------------------------------------------------------------------------


def test_registry_down_three_times_then_up_is_retried_with_growing_backoff(rig: Rig, episodes: Episodes) -> None:
    registry = FlakyRegistry(rig.registry, failures=3)
    uploader = rig.uploader(registry)
    ready = stage(rig.spool, episodes.complete[0])
    delays = []
    for attempt in (1, 2, 3):
        [result] = uploader.run_once()
        assert result.outcome == "retry" and "registry down" in result.detail
        assert result.retry_in_s is not None
        delays.append(result.retry_in_s)
        state = rig.spool.load_state(ready.name)
        assert state.uploaded and not state.registered and state.attempts == attempt == state.failures
        assert ready.is_file()  # nothing is deleted before registration
        [waiting] = uploader.run_once()  # not due yet: the registry is not asked
        assert waiting.outcome == "waiting" and registry.calls == attempt
        assert uploader.next_due() == pytest.approx(rig.clock() + result.retry_in_s)
        rig.clock.now += result.retry_in_s
    [result] = uploader.run_once()
    assert result.outcome == "registered" and registry.calls == 4 and len(rig.registry) == 1
    for k, delay in enumerate(delays):  # 0.5 s doubling, each with a 50-100 % jitter
        assert 0.5 * 2**k * 0.5 <= delay <= 0.5 * 2**k
    assert delays[0] < delays[1] < delays[2]
    assert not ready.exists()


def test_backoff_is_capped_and_jittered() -> None:
    rng = random.Random(0)
    delays = [backoff_delay(n, rng) for n in range(1, 20)]
    assert all(30.0 <= d <= 60.0 for d in delays[8:])
    assert len({round(d, 6) for d in delays[8:]}) == len(delays[8:])  # jittered: workers do not stampede


def test_run_loop_sleeps_through_backoff_until_the_store_is_back(rig: Rig, episodes: Episodes) -> None:
    store = FlakyStore(rig.store.url, failures=2)
    uploader = Uploader(rig.spool, store, rig.registry, rig.clock, rig.clock.sleep, rng=random.Random(2))
    stage(rig.spool, episodes.aborted)
    uploader.run(stop=lambda: not rig.spool.ready_names() or rig.clock.now > 2_000_000, idle_s=5.0)
    assert store.uploads == 3 and len(rig.registry) == 1
    assert len(rig.clock.sleeps) == 2 and rig.clock.sleeps[0] < rig.clock.sleeps[1] <= 1.0


def test_restart_resumes_where_it_stopped_registration_only(tmp_path: Path, rig: Rig, episodes: Episodes) -> None:
    ready = stage(rig.spool, episodes.aborted)
    down = DownRegistry()
    [result] = rig.uploader(down).run_once()
    assert result.outcome == "retry" and down.calls == 1
    record = result.record
    assert record is not None and rig.store.exists(record.object_key)
    # A new worker on the same spool. Its store is empty: were the upload repeated, the object would land there.
    empty = TrajectoryStore.from_url("memory://")
    clock = FakeClock(rig.clock.now + 3600)
    spool = Spool(rig.spool.root)
    assert spool.recover().recovered == []
    assert spool.load_state(ready.name).uploaded
    [resumed] = Uploader(spool, empty, rig.registry, clock, clock.sleep).run_once()
    assert resumed.outcome == "registered" and resumed.record == record
    assert not empty.exists(record.object_key)
    assert rig.registry.get(record.episode_id) == record


def test_drain_tries_every_item_once_more_despite_backoff(rig: Rig, episodes: Episodes) -> None:
    registry = FlakyRegistry(rig.registry, failures=2)
    uploader = rig.uploader(registry)
    for src in episodes.complete:
        stage(rig.spool, src)
    assert [r.outcome for r in uploader.run_once()] == ["retry", "retry"]
    assert [r.outcome for r in uploader.run_once()] == ["waiting", "waiting"]
    assert uploader.drain(deadline=rig.clock() - 1) == []  # past the deadline: nothing is started
    assert [r.outcome for r in uploader.drain(deadline=rig.clock() + 5)] == ["registered", "registered"]
    assert len(rig.registry) == 2 and rig.spool.ready_names() == []


# ---- recovery of a killed worker's files --------------------------------------------------------------------


def test_recover_moves_left_files_to_ready_as_interrupted_and_quarantines_garbage(rig: Rig, episodes: Episodes) -> None:
    spool = rig.spool
    rec_dir = spool.recording_dir
    shutil.copyfile(episodes.aborted, rec_dir / episodes.aborted.name)
    shutil.copyfile(episodes.complete[1], rec_dir / episodes.complete[1].name)  # closed, never committed
    (rec_dir / "garbage.mcap").write_bytes(b"this is not an mcap file at all")
    (rec_dir / "empty.mcap").write_bytes(b"")  # killed right after opening
    (rec_dir / "headless.mcap").write_bytes(episodes.aborted.read_bytes()[:40])  # cut before the episode header
    (rec_dir / "notes.txt").write_text("stray")
    report = spool.recover()
    assert sorted(p.name for p in report.recovered) == sorted([episodes.aborted.name, episodes.complete[1].name])
    reasons = {q.path.name: q.reason for q in report.quarantined}
    assert "bad magic" in reasons["garbage.mcap"]
    assert "bad magic" in reasons["empty.mcap"]
    assert "lacks the episode header" in reasons["headless.mcap"]
    assert "not a trajectory file name" in reasons["notes.txt"]
    assert list(rec_dir.iterdir()) == []
    for q in report.quarantined:
        info = json.loads(q.path.with_name(q.path.name + ".reason.json").read_text())
        assert info["reason"] == q.reason and info["source"] == "recording"
    state = spool.load_state(episodes.aborted.name)
    assert state.recovered and state.record is not None and state.record["status"] == "interrupted"
    assert state.sha256 == sha256_of(episodes.aborted)
    results = {r.name: r for r in rig.uploader().run_once()}
    aborted = results[episodes.aborted.name].record
    complete = results[episodes.complete[1].name].record
    assert aborted is not None and aborted.status == "interrupted" and aborted.truncated
    assert complete is not None and complete.status == "succeeded" and not complete.truncated
    assert len(rig.registry) == 2


def test_commit_refuses_files_outside_recording_and_taken_names(rig: Rig, episodes: Episodes, tmp_path: Path) -> None:
    with pytest.raises(SpoolError, match="not in the spool's recording folder"):
        rig.spool.commit(episodes.aborted)
    stage(rig.spool, episodes.aborted)
    again = rig.spool.recording_path(episodes.aborted.name)
    shutil.copyfile(episodes.aborted, again)
    with pytest.raises(SpoolError, match="already exists"):
        rig.spool.commit(again)
    with pytest.raises(SpoolError, match="not a plain file name"):
        rig.spool.recording_path("../escape.mcap")
    assert rig.spool.recording_path("x").name == "x.mcap"


CHILD = """
import sys, time
from pathlib import Path
from vrx_sim.collect import scripted_operator
from vrx_sim.session import SimSession
from vrx_sim.storage import Spool
from vrx_sim.world import shared_world

spool = Spool(Path(sys.argv[1]))
session = SimSession(shared_world("panda", "push"), operator_id="op-killed", out_dir=spool.recording_dir)
session.start_episode(11)
operator = scripted_operator(session, 11)
start = time.monotonic()
while True:
    msg = operator.act(session.tick_count * 0.01)
    if msg is not None:
        session.offer_input(msg)
    if session.tick().done:
        break
    print(session.tick_count, flush=True)
    time.sleep(max(0.0, start + session.tick_count * 0.01 - time.monotonic()))
time.sleep(60)
"""


def test_sigkilled_worker_trajectory_is_recovered_uploaded_and_registered_interrupted(rig: Rig, tmp_path: Path) -> None:
    script = tmp_path / "worker.py"
    script.write_text(textwrap.dedent(CHILD))
    child = subprocess.Popen(
        [sys.executable, str(script), str(rig.spool.root)], stdout=subprocess.PIPE, text=True, env=os.environ.copy()
    )
    assert child.stdout is not None
    reported: list[int] = []
    enough = threading.Event()

    def pump(lines: Iterator[str]) -> None:
        for line in lines:
            reported.append(int(line))
            if reported[-1] >= 200:
                enough.set()

    reader = threading.Thread(target=pump, args=(iter(child.stdout),), daemon=True)
    reader.start()
    try:
        assert enough.wait(60), "the worker never reached tick 200"
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)
        reader.join(10)
    assert child.returncode == -signal.SIGKILL
    written = reported[-1]
    report = Spool(rig.spool.root).recover()  # the restarted worker
    assert len(report.recovered) == 1 and report.quarantined == []
    [result] = rig.uploader().run_once()
    record = result.record
    assert result.outcome == "registered" and record is not None
    assert record.status == "interrupted" and record.truncated and record.operator_id == "op-killed"
    # At most 1 s (100 ticks) lost; one tick more than reported when the kill fell between a tick and its print.
    assert written - 100 <= record.ticks <= written + 1
    assert rig.registry.get(record.episode_id) == record
    assert hashlib.sha256(rig.store.read(record.object_key)).hexdigest() == record.sha256


def test_a_session_commits_its_closed_file_to_the_spool(tmp_path: Path) -> None:
    spool = Spool(tmp_path / "spool")
    session = SimSession(shared_world("panda", "push"), out_dir=spool.recording_dir, on_closed=spool.commit)
    session.start_episode(seed=4)
    for _ in range(30):
        session.tick()
    assert session.path is not None and session.path.parent == spool.recording_dir  # still being written
    session.end_episode("ended", "test over")
    assert not session.path.exists()
    assert (spool.ready_dir / session.path.name).exists()  # handed over for upload on close


def test_a_finisher_commits_the_closed_file_later_and_the_upload_reads_only_its_summary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    spool = Spool(tmp_path / "spool")
    later: list[Callable[[], None]] = []
    session = SimSession(
        shared_world("panda", "push"), out_dir=spool.recording_dir, on_closed=spool.commit, finisher=later.append
    )
    session.start_episode(seed=5)
    for _ in range(30):
        session.tick()
    outcome = session.end_episode("ended", "test over")
    path = session.path
    assert path is not None and len(later) == 1
    assert not list(spool.ready_dir.iterdir())  # not handed over before its last writes and its fsync ran
    later.pop()()
    assert not path.exists() and (spool.ready_dir / path.name).exists()
    traj = read_trajectory(spool.ready_dir / path.name)  # outcome, summary and footer written
    assert not traj.truncated and traj.outcome == outcome

    store = TrajectoryStore.from_url((tmp_path / "objects").as_uri())
    registry = LocalRegistry(tmp_path / "registry.sqlite")

    def whole_read(p: Path) -> None:
        raise AssertionError(f"{p} was read whole: a closed file's record comes from its summary")

    def hashed(p: Path) -> None:
        raise AssertionError(f"{p} was hashed again: its writer hashed it as it wrote it, and the object is a link")

    monkeypatch.setattr(reader_module, "read_trajectory", whole_read)
    monkeypatch.setattr(spool_module, "file_sha256", hashed)
    monkeypatch.setattr(store_module, "file_sha256", hashed)
    [result] = Uploader(spool, store, registry).run_once()
    assert result.outcome == "registered" and result.record is not None
    assert result.record.status == "ended" and result.record.reason == "test over" and not result.record.truncated
    assert result.record.ticks == outcome.ticks == 30
    stored = store.read(result.record.object_key)
    assert (hashlib.sha256(stored).hexdigest(), len(stored)) == (result.record.sha256, result.record.size_bytes)


def test_folder_store_links_a_file_of_its_file_system_and_copies_one_from_another(
    tmp_path: Path, episodes: Episodes, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = TrajectoryStore.from_url((tmp_path / "objects").as_uri())
    src = tmp_path / "a.mcap"
    shutil.copyfile(episodes.complete[0], src)
    sha = sha256_of(src)
    linked = store.upload("trajectories/t/a.mcap", src, sha)
    assert linked.created and src.samefile(tmp_path / "objects/trajectories/t/a.mcap")
    again = store.upload("trajectories/t/a.mcap", src, sha)
    assert not again.created and again.sha256 == sha  # the same content at the key: a no-op

    def cross_device(a: object, b: object) -> None:
        raise OSError(errno.EXDEV, "Invalid cross-device link")

    monkeypatch.setattr(os, "link", cross_device)
    copied = store.upload("trajectories/t/b.mcap", src, sha)
    target = tmp_path / "objects/trajectories/t/b.mcap"
    assert copied.created and not src.samefile(target) and target.read_bytes() == src.read_bytes()
    assert store.recorded_sha256("trajectories/t/b.mcap") == sha
