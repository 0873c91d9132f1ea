"""JSON answers serialised by pydantic directly (its Rust encoder), skipping FastAPI's second validation of
the returned model: the hot routes (registration, listing, stats) spend most of their time there otherwise.
The route still declares its response_model, so the OpenAPI document is unchanged."""

from __future__ import annotations

from fastapi import Response
from pydantic import BaseModel


def json_response(model: BaseModel, status_code: int = 200) -> Response:
    return Response(model.model_dump_json(), status_code=status_code, media_type="application/json")
