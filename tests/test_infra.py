"""The distributed stack's compose file, checked without a Docker engine: each service's VRX_* variables name
fields of that service's settings class (the classes ignore unknown variables, so a typo would pass silently),
each command names a module that exists, and no secret has a working default."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest
import yaml
from pydantic_settings import BaseSettings

from vrx_api.settings import ApiSettings
from vrx_replay.settings import ReplaySettings
from vrx_session.settings import SessionSettings
from vrx_sim.settings import SimWorkerSettings
from vrx_sim.worker.settings import WorkerSettings, ZenohSettings

INFRA = Path(__file__).resolve().parents[1] / "infra"
SETTINGS: dict[str, type[BaseSettings]] = {
    "VRX_API_": ApiSettings,
    "VRX_SESSION_": SessionSettings,
    "VRX_SIM_": SimWorkerSettings,
    "VRX_WORKER_": WorkerSettings,
    "VRX_ZENOH_": ZenohSettings,
    "VRX_REPLAY_": ReplaySettings,
}
SECRETS = ("TOKEN", "PASSWORD", "SECRET_ACCESS_KEY")


@pytest.fixture(scope="module")
def compose() -> dict[str, dict[str, object]]:
    return yaml.safe_load((INFRA / "compose.yaml").read_text())["services"]  # type: ignore[no-any-return]


def _ours(compose: dict[str, dict[str, object]]) -> dict[str, dict[str, object]]:
    return {name: svc for name, svc in compose.items() if svc.get("image") == "vrobotix:latest"}


def test_every_setting_names_a_field_of_its_service(compose: dict[str, dict[str, object]]) -> None:
    ours = _ours(compose)
    assert set(ours) == {"api", "session", "sim-worker", "replay-worker"}
    for name, service in ours.items():
        env = service["environment"]
        assert isinstance(env, dict)
        for var in (v for v in env if v.startswith("VRX_")):
            prefix = next((p for p in SETTINGS if var.startswith(p)), None)
            assert prefix is not None, f"{name}: {var} has no settings class"
            field = var[len(prefix) :].lower()
            assert field in SETTINGS[prefix].model_fields, (
                f"{name}: {var} is not a field of {SETTINGS[prefix].__name__}"
            )


def test_every_command_runs_a_module_that_exists(compose: dict[str, dict[str, object]]) -> None:
    for name, service in _ours(compose).items():
        command = service["command"]
        assert isinstance(command, list) and command[:2] == ["python", "-m"], name
        module = str(command[2])
        assert importlib.util.find_spec(module + ".__main__") or importlib.util.find_spec(module), (name, module)


def test_secrets_have_no_default(compose: dict[str, dict[str, object]]) -> None:
    for name, service in compose.items():
        for var, value in dict(service.get("environment") or {}).items():  # type: ignore[call-overload]
            if any(s in var for s in SECRETS):
                assert re.fullmatch(r"\$\{[A-Z_]+:\?[^}]+\}", str(value)), f"{name}: {var} must be required"


def test_the_image_installs_the_locked_environment() -> None:
    dockerfile = (INFRA / "Dockerfile").read_text()
    assert "uv sync --frozen" in dockerfile and "MUJOCO_GL=egl" in dockerfile
