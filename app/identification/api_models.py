"""REST for stored models (any role): GET /api/models, GET /api/models/{id} (the model file JSON
that ``sim.modelfile`` loads), GET /api/models/{id}/report (``?format=json`` (default): the
coefficient table with estimate, std and identified or not, the figures' URLs, the markdown and its
HTML rendering; ``format=md`` or ``html``: that text alone), GET /api/models/{id}/figures/{name}
(PNG; ``?token=`` for <img>).  The id "default" is always there (it has no report).
POST /api/sessions with ``model_id`` flies a stored model (app/training/api_sessions.py).
"""
from __future__ import annotations

import asyncio
from typing import Literal
from urllib.parse import quote

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response
from fastapi.responses import FileResponse, HTMLResponse, PlainTextResponse

from ..core.auth import Role, require_any, require_reader
from ..core.csp import DOCUMENT_POLICY
from ..core.paging import PAGE_HEADERS, Page, page, paged_list

router = APIRouter(prefix="/api", tags=["models"])


@router.get("/models", responses={200: {"headers": PAGE_HEADERS}})
def list_models(request: Request, response: Response, role: Role = Depends(require_any),
                p: Page = Depends(page)) -> list[dict]:
    """The default model, then the stored models, oldest first, a page at a time."""
    return paged_list(request.app.state.models.list(), p, request, response)


@router.get("/models/{model_id}")
def get_model_file(model_id: str, request: Request, role: Role = Depends(require_any)) -> dict:
    d = request.app.state.models.model_file(model_id)
    if d is None:
        raise HTTPException(404, f"no model with id {model_id!r}")
    return d


@router.get("/models/{model_id}/report",
            responses={200: {"content": {"application/json": {}, "text/markdown": {}, "text/html": {}}}})
async def get_model_report(model_id: str, request: Request,
                           format: Literal["json", "md", "html"] = Query("json"),
                           role: Role = Depends(require_reader)):
    models = request.app.state.models
    if models.get(model_id) is None:
        raise HTTPException(404, f"no model with id {model_id!r}")
    token = request.query_params.get("token")
    suffix = f"?token={quote(token)}" if token else ""

    def url(name: str) -> str:
        return f"/api/models/{model_id}/figures/{quote(name)}{suffix}"

    rep = await asyncio.to_thread(models.report, model_id, url)    # file reads and rendering: off the loop
    if rep is None:
        raise HTTPException(404, f"model {model_id!r} has no identification report (the default model "
                                 "comes from sim/data/default_mmg.json)")
    if format == "md":
        return PlainTextResponse(rep["markdown"], media_type="text/markdown; charset=utf-8")
    if format == "html":
        return HTMLResponse(f"<!doctype html><meta charset=utf-8><title>Report {model_id}</title>{rep['html']}",
                            headers={"Content-Security-Policy": DOCUMENT_POLICY})   # no script (app/core/csp.py)
    return rep


@router.get("/models/{model_id}/figures/{name}", response_class=FileResponse,
            responses={200: {"content": {"image/png": {}}}})
def get_model_figure(model_id: str, name: str, request: Request, role: Role = Depends(require_reader)):
    p = request.app.state.models.figure_path(model_id, name)
    if p is None:
        raise HTTPException(404, f"no figure {name!r} for model {model_id!r}")
    return FileResponse(p, media_type="image/png", headers={"X-Content-Type-Options": "nosniff"})
