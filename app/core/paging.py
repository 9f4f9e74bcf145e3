"""Paged lists: ``?limit=`` and ``?offset=`` on every list route (trials, identifications, models,
sessions), so that no list answer grows with the store.

The body stays a JSON array (the page's items, in the list's order); the headers say where it
is: ``X-Total-Count`` (items in the whole list) and, when there are more, ``Link: <...>;
rel="next"`` (RFC 8288).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

from fastapi import Query, Request, Response

DEFAULT_LIMIT = 200
MAX_LIMIT = 1000


@dataclass(frozen=True)
class Page:
    limit: int
    offset: int


def page(limit: int = Query(DEFAULT_LIMIT, ge=1, le=MAX_LIMIT,
                            description=f"at most this many items (default {DEFAULT_LIMIT}, at most {MAX_LIMIT})"),
         offset: int = Query(0, ge=0, le=10**9, description="skip this many items first")) -> Page:
    """The dependency of a list route: its page parameters."""
    return Page(limit, offset)


def set_headers(response: Response, request: Request, p: Page, total: int) -> None:
    response.headers["X-Total-Count"] = str(total)
    if p.offset + p.limit < total:
        nxt = request.url.include_query_params(limit=p.limit, offset=p.offset + p.limit)
        response.headers["Link"] = f'<{nxt.path}?{nxt.query}>; rel="next"'


def paged_list(items: Sequence, p: Page, request: Request, response: Response) -> list:
    """A page of an in-memory list (sessions, models), with the headers."""
    set_headers(response, request, p, len(items))
    return list(items[p.offset:p.offset + p.limit])


def paged_query(fetch: Callable[[int, int], list], total: int, p: Page, request: Request,
                response: Response) -> list:
    """A page fetched by ``fetch(limit, offset)`` (an SQL LIMIT/OFFSET), of ``total`` items."""
    set_headers(response, request, p, total)
    return fetch(p.limit, p.offset) if p.offset < total else []


PAGE_HEADERS = {"X-Total-Count": {"description": "items in the whole list", "schema": {"type": "integer"}},
                "Link": {"description": "the next page, when there is one: <url>; rel=\"next\"",
                         "schema": {"type": "string"}}}
