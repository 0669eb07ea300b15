"""Pagination of list endpoints: ``?limit=&page_token=`` -> one page + ``next_page_token``.

Items are ordered by ``(created_at, id)``; a page token is the opaque (URL-safe base64 JSON)
position of the last item of the previous page, so pages stay right when items are added or
deleted between requests (keyset pagination, no offsets). An unreadable token is a 400.
"""
from __future__ import annotations

import base64
import json
from typing import Annotated, Callable, Sequence, TypeVar

from fastapi import Query
from pydantic import BaseModel

from ..core.errors import ApiError
from .schemas import JobPublic, MapsPublic

T = TypeVar("T")
DEFAULT_LIMIT = 100
MAX_LIMIT = 1000

Limit = Annotated[int, Query(ge=1, le=MAX_LIMIT, description="items per page")]
PageToken = Annotated[str | None, Query(max_length=512, description="next_page_token of the "
                                        "previous page")]


def _encode(position: tuple[float, str]) -> str:
    raw = json.dumps([position[0], position[1]], separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def _decode(token: str) -> tuple[float, str]:
    try:
        raw = base64.urlsafe_b64decode(token + "=" * (-len(token) % 4))
        created, ident = json.loads(raw)
        if isinstance(created, bool) or not isinstance(created, (int, float)) \
                or not isinstance(ident, str):
            raise ValueError
        return float(created), ident
    except (ValueError, TypeError, UnicodeDecodeError):
        raise ApiError(400, "bad_request", "invalid page_token: pass next_page_token as given") from None


def page(items: Sequence[T], key: Callable[[T], tuple[float, str]], limit: int,
         token: str | None) -> tuple[list[T], str | None]:
    """-> (the page, the next page's token or None at the end)."""
    ordered = sorted(items, key=key)
    if token:
        after = _decode(token)
        ordered = [x for x in ordered if key(x) > after]
    out = ordered[:limit]
    more = len(ordered) > limit
    return out, (_encode(key(out[-1])) if more and out else None)


class MapsPage(MapsPublic):
    next_page_token: str | None = None


class JobsPage(BaseModel):
    jobs: list[JobPublic]
    next_page_token: str | None = None
