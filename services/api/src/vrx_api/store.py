"""Downloads from the object store: streamed through the API from a local folder, or a redirect to a
presigned URL on S3 (the bytes then never pass through the API)."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import timedelta

import obstore as obs
from fastapi import HTTPException
from fastapi.responses import RedirectResponse, Response, StreamingResponse
from obstore.exceptions import BaseError
from obstore.store import S3Store

from vrx_api.context import ApiContext

CHUNK = 1 << 20


def download_response(context: ApiContext, key: str, *, filename: str, media_type: str) -> Response:
    """The object at `key` as a response; 404 when the store holds no such object, 503 when it cannot be read."""
    store = context.store.store
    if isinstance(store, S3Store):
        try:
            url = obs.sign(store, "GET", key, timedelta(seconds=context.settings.presign_ttl_s))
        except BaseError as exc:
            raise HTTPException(503, f"cannot sign a download URL for {key!r}: {exc}") from exc
        return RedirectResponse(str(url), status_code=307)
    try:
        result = obs.get(store, key)
    except FileNotFoundError as exc:
        raise HTTPException(404, f"object {key!r} is missing from the object store") from exc
    except ValueError as exc:  # a key the store refuses as a path (registered before keys were checked)
        raise HTTPException(404, f"object key {key!r} is not a valid store path: {exc}") from exc
    except (BaseError, OSError) as exc:
        raise HTTPException(503, f"object store: cannot read {key!r}: {exc}; try again later") from exc

    def chunks() -> Iterator[bytes]:
        for block in result.stream(min_chunk_size=CHUNK):
            yield bytes(block)

    headers = {"Content-Disposition": f'attachment; filename="{filename}"'}
    headers["Content-Length"] = str(result.meta["size"])
    return StreamingResponse(chunks(), media_type=media_type, headers=headers)
