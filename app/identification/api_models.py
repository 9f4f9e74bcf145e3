"""REST for stored models (any role): GET /api/models, GET /api/models/{id} (the model file JSON
that ``sim.modelfile`` loads), GET /api/models/{id}/report (``?format=json`` (default): the
coefficient table with estimate, std and identified or not, the figures' URLs, the markdown and its
HTML rendering; ``format=md`` or ``html``: that text alone), GET /api/models/{id}/figures/{name}
(PNG; ``?token=`` for <img>), GET /api/models/{id}/fmu (the model as an FMI 2.0 co-simulation FMU,
ident.fmu: built in a thread, at most ``fmu_exports`` at once).  The id "default" is always there
(it has no report).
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


@router.get("/models/{model_id}/fmu", response_class=Response,
            responses={200: {"content": {"application/octet-stream": {}}, "description": "the FMU (a zip file)"},
                       404: {"description": "no such model"},
                       422: {"description": "the stored model file cannot be made into an FMU (the detail says why)"},
                       429: {"description": "ACV_FMU_EXPORTS exports are being built; retry after Retry-After"},
                       503: {"description": "no C compiler on the server, or it failed"}})
async def get_model_fmu(model_id: str, request: Request,
                        sources_only: bool = Query(False, description="the C sources without the linux64 binary "
                                                   "(no compile; as acv-ident export-fmu --sources-only)"),
                        role: Role = Depends(require_any)):
    """The model as an FMI 2.0 co-simulation FMU (README "The model in other simulators")."""
    from ident.fmu import CompilerError, FMUExportError, build_fmu, model_identifier
    models, state = request.app.state.models, request.app.state
    if models.get(model_id) is None:
        raise HTTPException(404, f"no model with id {model_id!r}")
    limit = request.app.state.settings.fmu_exports
    busy = getattr(state, "fmu_exports_busy", 0)
    if busy >= limit:
        raise HTTPException(429, f"{busy} FMU exports are being built (at most {limit} at once, ACV_FMU_EXPORTS); "
                                 "retry in a few seconds", headers={"Retry-After": "2"})
    state.fmu_exports_busy = busy + 1          # the event loop's thread only: no lock needed

    def build():
        d = models.model_file(model_id)
        return None if d is None else (build_fmu(d, sources_only=sources_only),
                                       d.get("name") if isinstance(d, dict) else None)

    try:
        out = await asyncio.to_thread(build)      # file read, code generation and the C compile: off the loop
    except FMUExportError as e:
        raise HTTPException(422, f"model {model_id!r}: {e}") from e
    except ValueError as e:                    # a stored file that is not JSON
        raise HTTPException(422, f"model {model_id!r}: its model file cannot be read ({e})") from e
    except CompilerError as e:
        raise HTTPException(503, f"the FMU cannot be built on this server: {e} (?sources_only=true: the C "
                                 "sources without the binary)") from e
    finally:
        state.fmu_exports_busy -= 1
    if out is None:
        raise HTTPException(404, f"model {model_id!r} has no model file")
    data, name = out
    fname = f"{model_identifier(name if isinstance(name, str) else model_id)}.fmu"
    return Response(data, media_type="application/octet-stream",
                    headers={"Content-Disposition": f'attachment; filename="{fname}"'})


@router.get("/models/{model_id}/figures/{name}", response_class=FileResponse,
            responses={200: {"content": {"image/png": {}}}})
def get_model_figure(model_id: str, name: str, request: Request, role: Role = Depends(require_reader)):
    p = request.app.state.models.figure_path(model_id, name)
    if p is None:
        raise HTTPException(404, f"no figure {name!r} for model {model_id!r}")
    return FileResponse(p, media_type="image/png", headers={"X-Content-Type-Options": "nosniff"})
