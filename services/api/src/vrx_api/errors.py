"""Errors the routes raise, each an HTTP answer whose detail says what is wrong and what to do."""

from __future__ import annotations

from typing import Any

from fastapi import HTTPException


def not_found(kind: str, ident: str) -> HTTPException:
    return HTTPException(404, f"{kind} {ident!r} does not exist")


def conflict(message: str) -> HTTPException:
    return HTTPException(409, message)


def unauthorized(message: str) -> HTTPException:
    return HTTPException(401, message, headers={"WWW-Authenticate": "Bearer"})


def forbidden(roles: tuple[str, ...], role: str) -> HTTPException:
    return HTTPException(403, f"this route needs the role {' or '.join(roles)}; the token's role is {role}")


Responses = dict[int | str, dict[str, Any]]
FORBIDDEN: Responses = {403: {"description": "The token's role may not use this route (the detail names the roles)."}}
