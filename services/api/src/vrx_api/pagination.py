"""Opaque keyset cursors: ``(registered_at, id)`` of the last row of a page, base64url JSON."""

from __future__ import annotations

import base64
import binascii
import json
from datetime import datetime
from typing import Any

import sqlalchemy as sa
from fastapi.exceptions import RequestValidationError

from vrx_schemas.db.base import UTCDateTime


def encode(at: datetime, ident: str) -> str:
    raw = json.dumps([at.isoformat(), ident], separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def decode(cursor: str) -> tuple[datetime, str]:
    """The position in `cursor`; a 422 naming the query parameter when it is not one this API wrote."""
    try:
        raw = base64.urlsafe_b64decode(cursor + "=" * (-len(cursor) % 4))
        at, ident = json.loads(raw)
        parsed = datetime.fromisoformat(at)
        if not isinstance(ident, str) or parsed.tzinfo is None:
            raise ValueError
    except (ValueError, TypeError, binascii.Error, UnicodeDecodeError):
        raise RequestValidationError(
            [
                {
                    "type": "value_error",
                    "loc": ("query", "cursor"),
                    "msg": "not a cursor from this API: pass the next_cursor of the previous page",
                    "input": cursor,
                }
            ]
        ) from None
    return parsed, ident


def before(at_column: Any, id_column: Any, cursor: str) -> Any:
    """The rows after `cursor` in newest-first order: ``(at, id) < cursor's (at, id)`` (a row comparison, which
    PostgreSQL answers with a range scan of the ``(..., at, id)`` indexes)."""
    at, ident = decode(cursor)
    return sa.tuple_(at_column, id_column) < sa.tuple_(
        sa.bindparam(None, at, type_=UTCDateTime()), sa.bindparam(None, ident, type_=sa.String())
    )
