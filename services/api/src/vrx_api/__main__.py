"""``python -m vrx_api``: the API under uvicorn, with JSON logs; settings from ``VRX_API_*``."""

from __future__ import annotations

import sys

import uvicorn

from vrx_api.app import create_app
from vrx_api.logs import configure
from vrx_api.settings import ApiSettings, SettingsError


def main() -> int:
    settings = ApiSettings()
    configure(settings.log_level)
    try:
        app = create_app(settings)
    except SettingsError as exc:
        sys.stderr.write(f"vrx_api: {exc}\n")
        return 2
    uvicorn.run(app, host=settings.host, port=settings.port, log_config=None, access_log=False)
    return 0


if __name__ == "__main__":
    sys.exit(main())
