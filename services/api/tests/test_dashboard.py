"""The dashboard in real headless Chromium (Playwright) against a real uvicorn server on PostgreSQL, with
trajectories recorded by the simulation core and uploaded to the object store as sim-workers do: the pages load
with the data, the plots have one mark per group, the 3D replay draws and plays, a QA reject round-trips.

One server, one database and one browser serve the whole module (the recording takes a few seconds); each test
opens its own browser context, so sessionStorage (the token) starts empty.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import mujoco
import numpy as np
import pytest
from playwright.sync_api import Browser, Page, sync_playwright

from vrx_api.app import create_app
from vrx_api.dashboard.cache import LruCache
from vrx_api.dashboard.geometry import fit_mesh, model_geometry
from vrx_api.dashboard.scene import frame_rows
from vrx_api.server import running_server
from vrx_api.testing import ADMIN, ADMIN_SECRET, SERVICE, bearer, postgres_database, record, settings_for
from vrx_sim.collect import run_episode
from vrx_sim.recording import read_trajectory
from vrx_sim.replay import replay_model
from vrx_sim.session import SimSession
from vrx_sim.storage.layout import TrajectoryRecord
from vrx_sim.storage.store import TrajectoryStore, file_sha256
from vrx_sim.world import shared_world

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu"]
BACKGROUND = (238, 241, 245)  # the replay's clear colour


@dataclass
class Stack:
    base: str
    http: httpx.Client
    campaign_id: str
    operator_id: str
    operator_secret: str
    recorded: list[str]  # trajectories with a real file in the store
    synthetic: list[str]  # registered records whose file was never uploaded
    recordings: dict[str, Path]
    export_id: str

    def get(self, path: str, headers: dict[str, str] = ADMIN, **params: Any) -> Any:
        reply = self.http.get(path, headers=headers, params=params)
        assert reply.status_code == 200, reply.text
        return reply.json()


def _post(http: httpx.Client, path: str, body: dict[str, Any], headers: dict[str, str] = ADMIN) -> Any:
    reply = http.post(path, json=body, headers=headers)
    assert reply.status_code in (200, 201), reply.text
    return reply.json()


def _record_and_register(
    http: httpx.Client, store: TrajectoryStore, folder: Path, campaign: str, operator: str
) -> dict[str, Path]:
    """Two push episodes driven by the scripted operator, uploaded and registered like a sim-worker does."""
    session = SimSession(
        shared_world("panda", "push"), mode="controller", operator_id=operator, out_dir=folder, campaign_id=campaign
    )
    paths = {}
    for seed in (0, 1):
        run = run_episode(session, seed)
        assert run.path is not None
        sha, size = file_sha256(run.path)
        rec = TrajectoryRecord.from_trajectory(read_trajectory(run.path), sha256=sha, size_bytes=size)
        store.upload(rec.object_key, run.path, sha)
        _post(http, "/api/v1/trajectories", rec.to_dict(), SERVICE)
        paths[rec.episode_id] = run.path
    return paths


def _seed(http: httpx.Client, store: TrajectoryStore, folder: Path) -> Stack:
    campaign = _post(
        http, "/api/v1/campaigns",
        {"name": "push-controller", "task": "push", "control_mode": "controller", "target_successes": 4,
         "state": "active"},
    )["id"]  # fmt: skip
    ada = _post(http, "/api/v1/operators", {"name": "Ada", "role": "operator"})
    operator, operator_secret = ada["operator"]["id"], ada["token"]["secret"]
    recordings = _record_and_register(http, store, folder, campaign, operator)
    synthetic = []
    for i, (task, mode, who, ok) in enumerate(
        [
            ("place", "controller", "op-bob", True),
            ("place", "posture", "op-bob", False),
            ("stack", "posture", "op-cy", True),
            ("stack", "posture", "op-cy", True),
            ("place", "controller", "op-cy", True),
        ]
    ):
        rec = record(
            f"ep-syn-{i}", task=task, control_mode=mode, operator_id=who, success=ok,
            status="succeeded" if ok else "failed", duration_s=10.0 + i, ticks=1000 + 100 * i,
        )  # fmt: skip
        _post(http, "/api/v1/trajectories", rec, SERVICE)
        synthetic.append(rec["episode_id"])
    odd = record("ep-odd-key", object_key="trajectories/../elsewhere.mcap")  # a key stepping out of its prefix
    refused = http.post("/api/v1/trajectories", json=odd, headers=SERVICE)
    assert refused.status_code == 422 and "object_key" in refused.text
    _post(http, "/api/v1/sessions", {"id": "s-live", "operator_id": operator, "campaign_id": campaign,
                                     "worker_id": "w-1"}, SERVICE)  # fmt: skip
    reply = http.put("/api/v1/workers/w-1", json={"robots": ["panda"], "scenes": ["panda/push"], "sessions": 1,
                                                  "capacity": 8}, headers=SERVICE)  # fmt: skip
    assert reply.status_code == 200, reply.text
    dataset = _post(http, "/api/v1/datasets", {"name": "push-v1", "selection": {"campaign_ids": [campaign]}})["id"]
    export = _post(http, f"/api/v1/datasets/{dataset}/exports", {"formats": ["hdf5"]})["id"]
    reply = http.patch(f"/api/v1/exports/{export}", json={"state": "running", "progress": 0.5}, headers=SERVICE)
    assert reply.status_code == 200, reply.text
    _post(http, "/api/v1/training-runs", {"name": "moe-push", "export_id": export})
    return Stack(
        base=str(http.base_url).rstrip("/"), http=http, campaign_id=campaign, operator_id=operator,
        operator_secret=operator_secret,
        recorded=sorted(recordings), synthetic=synthetic, recordings=recordings, export_id=export,
    )  # fmt: skip


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    data_dir = tmp_path_factory.mktemp("dashboard")
    with postgres_database("vrx_test_dashboard") as url:
        settings = settings_for(url, data_dir, worker_live_s=3600.0)  # the heartbeat stays live all module long
        app = create_app(settings, sender=lambda name, payload: None)
        with running_server(app) as base, httpx.Client(base_url=base, timeout=60) as http:
            store = TrajectoryStore.from_url(settings.resolved_store_url())
            folder = data_dir / "recorded"
            folder.mkdir()
            yield _seed(http, store, folder)


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser: Browser) -> Iterator[Page]:
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    yield pg
    context.close()
    assert not errors, f"uncaught errors in the page: {errors}"


def login(page: Page, stack: Stack, secret: str = ADMIN_SECRET, fragment: str = "") -> None:
    page.goto(f"{stack.base}/dashboard/{fragment}")
    page.fill("#token", secret)
    page.click("#login button[type=submit]")


def until(page: Page, predicate: str, timeout_s: float = 10.0) -> None:
    """Polls a JS function until it returns true (page.wait_for_function evaluates strings, which the
    dashboard's Content-Security-Policy forbids, as it should)."""
    deadline = time.monotonic() + timeout_s
    while not page.evaluate(predicate):
        if time.monotonic() > deadline:
            raise AssertionError(f"still false after {timeout_s} s: {predicate}")
        page.wait_for_timeout(50)


def marks(page: Page, plot: str) -> int:
    return page.locator(f"#{plot} rect.mark").count()


def rows(page: Page, table: str) -> int:
    return page.locator(f"#{table} tbody tr").count()


# ---- pure parts ---------------------------------------------------------------------------------------------
def test_decimation_keeps_the_shape_within_the_budget() -> None:
    spec = mujoco.MjSpec()
    spec.add_mesh(name="ball", uservert=_sphere_vertices(4000).reshape(-1).tolist())
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="ball")
    model = spec.compile()
    vertices = np.asarray(model.mesh_vert, dtype=np.float64)
    faces = np.asarray(model.mesh_face, dtype=np.int64)
    mesh = fit_mesh(vertices, faces, 600)
    assert 300 <= mesh.triangles <= 600 < faces.shape[0]
    assert int(mesh.faces.max()) < mesh.vertices.shape[0]
    np.testing.assert_allclose(mesh.vertices.min(axis=0), vertices.min(axis=0), atol=0.01)
    np.testing.assert_allclose(mesh.vertices.max(axis=0), vertices.max(axis=0), atol=0.01)
    geometry = model_geometry(model, max_triangles=200)
    assert geometry.meshes[0].triangles <= 200 < geometry.source_triangles


def _sphere_vertices(n: int) -> np.ndarray[Any, np.dtype[np.float64]]:
    golden = np.pi * (3.0 - np.sqrt(5.0))
    i = np.arange(n)
    z = 1 - 2 * (i + 0.5) / n
    r = np.sqrt(1 - z * z)
    return 0.1 * np.stack([r * np.cos(golden * i), r * np.sin(golden * i), z], axis=1)


# ---- the scene endpoint -------------------------------------------------------------------------------------
def test_scene_holds_the_recorded_poses_and_is_cached(stack: Stack) -> None:
    episode = stack.recorded[0]
    url = f"/api/v1/trajectories/{episode}/scene"
    first = stack.http.get(url, headers=ADMIN | {"Accept-Encoding": "gzip"})
    assert first.status_code == 200, first.text
    assert first.headers["content-encoding"] == "gzip"
    scene = first.json()
    traj = read_trajectory(stack.recordings[episode])
    rows_shown = frame_rows(traj.tick, traj.header.tick_hz, 20.0)
    assert scene["frames"] == len(rows_shown) == len(scene["time_s"]) == len(scene["phase"])
    assert len(scene["poses"]) == scene["frames"] * len(scene["bodies"]) * 7
    model = replay_model(traj)
    data = mujoco.MjData(model)
    last = int(rows_shown[-1])
    data.qpos[:] = traj.qpos[last]
    data.mocap_pos[:] = traj.mocap_pos[last].reshape(-1, 3)
    mujoco.mj_kinematics(model, data)
    cube = scene["bodies"].index("cube")
    at = ((scene["frames"] - 1) * len(scene["bodies"]) + cube) * 7
    np.testing.assert_allclose(scene["poses"][at : at + 3], data.body("cube").xpos, atol=1e-5)
    assert {g["kind"] for g in scene["geoms"]} >= {"box", "mesh", "plane"}
    assert 0 < scene["triangles"] < scene["source_triangles"]

    again = stack.http.get(url, headers=ADMIN | {"If-None-Match": first.headers["etag"]})
    assert again.status_code == 304
    plain = stack.http.get(url, headers=ADMIN | {"Accept-Encoding": "identity"})
    assert plain.status_code == 200 and "content-encoding" not in plain.headers
    assert plain.json() == scene
    assert plain.elapsed.total_seconds() < 0.2, "a cached scene must be served at once"


def test_scene_errors_name_the_problem(stack: Stack) -> None:
    missing = stack.http.get(f"/api/v1/trajectories/{stack.synthetic[0]}/scene", headers=ADMIN)
    assert missing.status_code == 404 and "not in the store" in missing.json()["detail"]
    assert stack.http.get("/api/v1/trajectories/nope/scene", headers=ADMIN).status_code == 404
    assert stack.http.get(f"/api/v1/trajectories/{stack.recorded[0]}/scene", params={"hz": 0},
                          headers=ADMIN).status_code == 422  # fmt: skip
    assert stack.http.get(f"/api/v1/trajectories/{stack.recorded[0]}/scene").status_code == 401


def test_scene_is_visible_to_whoever_may_read_the_trajectory(stack: Stack) -> None:
    url = f"/api/v1/trajectories/{stack.recorded[0]}/scene"
    own = stack.http.get(url, headers=bearer(stack.operator_secret))
    assert own.status_code == 200 and own.json()["trajectory_id"] == stack.recorded[0]
    for role, status in (("operator", 404), ("consumer", 200)):
        other = _post(stack.http, "/api/v1/operators", {"name": f"other {role}", "role": role})["token"]["secret"]
        assert stack.http.get(url, headers=bearer(other)).status_code == status, role


def test_cache_builds_each_key_once_and_evicts_the_oldest() -> None:
    cache: LruCache[str, int] = LruCache(max_entries=2)
    calls: list[str] = []

    def slow(key: str) -> int:
        calls.append(key)
        time.sleep(0.05)
        return len(calls)

    with ThreadPoolExecutor(4) as pool:
        values = list(pool.map(lambda _: cache.get_or_build("a", lambda: slow("a")), range(4)))
    assert values == [1, 1, 1, 1] and calls == ["a"]
    cache.get_or_build("b", lambda: slow("b"))
    cache.get("a")  # a is now the most recent
    cache.get_or_build("c", lambda: slow("c"))
    assert cache.get("b") is None and cache.get("a") == 1 and len(cache) == 2


def test_exports_are_listed_newest_first(stack: Stack) -> None:
    listed = stack.get("/api/v1/exports")
    assert [e["id"] for e in listed["items"]] == [stack.export_id]
    assert listed["items"][0]["state"] == "running"
    assert stack.get("/api/v1/exports", state="done")["items"] == []
    assert stack.http.get("/api/v1/exports", headers=SERVICE).status_code == 403


# ---- the pages in Chromium ------------------------------------------------------------------------------------
def test_login_keeps_the_token_out_of_urls(page: Page, stack: Stack) -> None:
    login(page, stack, secret="not-a-token")
    page.wait_for_selector("#login-error:has-text('unknown')")
    login(page, stack)
    page.wait_for_selector("#stat-trajectories")
    assert page.evaluate("sessionStorage.getItem('vrx.dashboard.token')") == ADMIN_SECRET
    assert ADMIN_SECRET not in page.url
    page.click("#logout")
    page.wait_for_selector("#token")
    assert page.evaluate("sessionStorage.getItem('vrx.dashboard.token')") is None


def test_overview_shows_counts_progress_and_plots(page: Page, stack: Stack) -> None:
    stats = stack.get("/api/v1/stats")
    login(page, stack)
    page.wait_for_selector("#plot-success-mode")
    assert page.text_content("#stat-trajectories") == str(stats["trajectories"])
    assert stats["trajectories"] == len(stack.recorded) + len(stack.synthetic)
    assert page.text_content("#stat-successes") == str(stats["successes"])
    assert page.text_content("#stat-live-sessions") == "1"
    assert page.text_content("#stat-live-workers") == "1"
    modes = {(g["task"], g["control_mode"]) for g in stats["groups"]}
    operators = {g["operator_id"] for g in stats["groups"]}
    assert marks(page, "plot-success-mode") == marks(page, "plot-time-mode") == len(modes)
    assert marks(page, "plot-success-operator") == len(operators)
    assert marks(page, "plot-campaigns") == len(stats["campaigns"]) == 1
    campaign = stats["campaigns"][0]
    bar = page.locator("#plot-campaigns rect.mark")
    assert float(bar.get_attribute("data-value") or "nan") == pytest.approx(campaign["fraction"])
    place_controller = page.locator("#plot-success-mode rect.mark[data-label='place · controller']")
    assert float(place_controller.get_attribute("data-value") or "nan") == 1.0
    assert rows(page, "live-sessions") == 1 and rows(page, "workers") == 1
    assert page.locator("#live-sessions tbody td").first.text_content() == "s-live"

    page.select_option("#overview-campaign", stack.campaign_id)
    one = stack.get("/api/v1/stats", campaign_id=stack.campaign_id)
    page.wait_for_selector(f"#stat-trajectories:text-is('{one['trajectories']}')")
    assert one["trajectories"] == len(stack.recorded)
    assert marks(page, "plot-success-mode") == len({(g["task"], g["control_mode"]) for g in one["groups"]})


def test_browser_filters_and_pages(page: Page, stack: Stack) -> None:
    login(page, stack, fragment="#/trajectories?limit=5")
    page.wait_for_selector("#trajectory-table")
    assert rows(page, "trajectory-table") == 5
    page.click("#page-next")
    page.wait_for_selector("#page-number:has-text('page 2')")
    assert rows(page, "trajectory-table") == len(stack.recorded) + len(stack.synthetic) - 5
    assert page.is_disabled("#page-next")
    page.click("#page-prev")
    page.wait_for_selector("#page-number:has-text('page 1')")
    page.select_option("#filter-operator_id", stack.operator_id)
    page.select_option("#filter-limit", "25")
    page.click("#filters button[type=submit]")
    until(page, "() => document.querySelectorAll('#trajectory-table tbody tr').length === 2")
    shown = sorted(page.locator("#trajectory-table a.trajectory-link").all_text_contents())
    api = stack.get("/api/v1/trajectories", operator_id=stack.operator_id)["items"]
    assert shown == sorted(t["id"] for t in api) == stack.recorded
    page.fill("#filter-task", "stack")
    page.select_option("#filter-operator_id", "")
    page.click("#filters button[type=submit]")
    until(page, "() => document.querySelectorAll('#trajectory-table tbody tr').length === 2")


def _painted(page: Page) -> tuple[float, str]:
    """The share of the replay canvas that is not background, and the image itself (as a data URL)."""
    result = page.evaluate(
        """([r, g, b]) => {
            const c = document.getElementById('replay-canvas');
            const copy = document.createElement('canvas');
            copy.width = c.width; copy.height = c.height;
            const ctx = copy.getContext('2d');
            ctx.drawImage(c, 0, 0);
            const px = ctx.getImageData(0, 0, c.width, c.height).data;
            let other = 0;
            for (let i = 0; i < px.length; i += 4)
                if (Math.abs(px[i] - r) + Math.abs(px[i + 1] - g) + Math.abs(px[i + 2] - b) > 24) other++;
            return [other / (px.length / 4), c.toDataURL()];
        }""",
        list(BACKGROUND),
    )
    return float(result[0]), str(result[1])


def test_trajectory_page_replays_in_3d_and_a_reject_round_trips(page: Page, stack: Stack) -> None:
    episode = stack.recorded[1]
    row = stack.get(f"/api/v1/trajectories/{episode}")
    login(page, stack, fragment=f"#/trajectory/{episode}")
    page.wait_for_selector("#replay-canvas")
    assert page.text_content("dd[data-field='Ticks']") == str(row["ticks"])
    assert page.evaluate("!!document.getElementById('replay-canvas').getContext('webgl2')")
    until(page, "() => Number(document.getElementById('replay').dataset.rendered) > 0")
    painted, first_image = _painted(page)
    assert painted > 0.05, f"the replay drew {painted:.1%} of its canvas"
    frames = int(page.get_attribute("#replay", "data-frames") or 0)
    assert frames > 10
    page.click("#replay-play")
    until(page, "() => Number(document.getElementById('replay').dataset.frame) >= 5")
    page.click("#replay-play")  # pause
    assert page.get_attribute("#replay", "data-playing") == "false"
    paused_at = int(page.get_attribute("#replay", "data-frame") or 0)
    page.wait_for_timeout(300)
    assert int(page.get_attribute("#replay", "data-frame") or 0) == paused_at
    rendered = int(page.get_attribute("#replay", "data-rendered") or 0)
    page.eval_on_selector(
        "#replay-scrub", "(el, v) => { el.value = v; el.dispatchEvent(new Event('input')); }", str(frames - 1)
    )
    until(page, f"() => document.getElementById('replay').dataset.frame === '{frames - 1}'")
    until(page, f"() => Number(document.getElementById('replay').dataset.rendered) > {rendered}")
    _, last_image = _painted(page)
    assert last_image != first_image, "the bodies did not move between the first and the last frame"

    with page.expect_download() as fetched:
        page.click("#download")
    saved = fetched.value.path()
    assert saved.read_bytes() == stack.recordings[episode].read_bytes()
    assert fetched.value.suggested_filename == f"{episode}.mcap"

    page.fill("#qa-reason-input", "cube pushed past the target")
    page.click("#qa-reject")
    # The page says "Saved" once it has shown the new label and then the new history (a second request).
    page.wait_for_selector("#qa-message:has-text('Saved: reject.')")
    assert page.text_content("#qa-label") == "reject"
    assert "cube pushed past the target" in (page.text_content("#qa-reason") or "")
    assert rows(page, "qa-history") == 1
    stored = stack.get(f"/api/v1/trajectories/{episode}")
    assert (stored["qa_label"], stored["qa_reason"]) == ("reject", "cube pushed past the target")


def test_replay_of_a_trajectory_without_file_says_why(page: Page, stack: Stack) -> None:
    login(page, stack, fragment=f"#/trajectory/{stack.synthetic[0]}")
    page.wait_for_selector("#replay-error")
    assert "not in the store" in (page.text_content("#replay-error") or "")


def test_jobs_page_shows_exports_and_training_runs(page: Page, stack: Stack) -> None:
    login(page, stack, fragment="#/jobs")
    page.wait_for_selector("#exports")
    assert rows(page, "exports") == 1 and rows(page, "training-runs") == 1
    assert page.locator("#exports tbody td").first.text_content() == stack.export_id
    assert "running" in (page.text_content("#exports tbody") or "")
    assert page.eval_on_selector("#exports progress", "el => el.value") == 0.5
    assert "moe-push" in (page.text_content("#training-runs tbody") or "")
    assert page.locator("#evaluations.empty").count() == 1
