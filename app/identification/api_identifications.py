"""REST for identification jobs, their progress stream, and the identification page.

POST /api/identifications {trial_ids, method, options, held_out_trial_ids} -> 202 {id, status, ...} (instructor;
429 when the queue is full); GET /api/identifications; GET /api/identifications/{id} ->
{status queued|running|done|failed|cancelled, progress 0..1, message, model_id, error, ...};
POST /api/identifications/{id}/cancel (instructor; 409 when it has already ended);
DELETE /api/identifications/{id} (instructor; 204; 409 while it is queued or running: cancel it first);
GET /api/identifications/{id}/events: server-sent events, one ``status`` event (the same JSON as
GET) at once and on every change, ending after the final status; ``?token=`` for EventSource.
GET /identify: the identification page (static/identify.html).
"""
from __future__ import annotations

import asyncio
import json
from typing import Literal

from fastapi import APIRouter, Depends, HTTPException, Request, status
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, ConfigDict, Field

from ident.errors import IdentificationError

from ..core.auth import Role, require_any, require_instructor, require_reader
from ..core.paging import PAGE_HEADERS, Page, page, paged_query
from .jobs import TERMINAL, JobOptions, JobStateError, QueueFull
from ..core.pages import HEADERS, STATIC, TYPES

router = APIRouter(tags=["identifications"])

KEEPALIVE_S = 15.0
JOB_ID = r"^j-[0-9a-f]{12}$"


class IdentificationCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    trial_ids: list[str] = Field(min_length=1, max_length=50,
                                 description="ids of stored trials (POST /api/trials)")
    method: Literal["ekf", "ls", "oe"] = Field("ekf", description="ekf (augmented-state EKF), ls (equation-"
                                                                   "error least squares) or oe (output error)")
    held_out_trial_ids: list[str] = Field(default_factory=list, max_length=50,
                                          description="ids of stored trials not fitted, on which the "
                                                      "report validates the model (default: none, and "
                                                      "the report validates on the fitted trials, saying so)")
    options: JobOptions = Field(default_factory=JobOptions,
                                description="ident.options.IdentifyOptions (free, prior_std, passes, ...; the one "
                                            "schema of the identification options) and base_model_id (a "
                                            "stored model to start from; default 'default')")


def check_options(options: JobOptions, method: str | None = None) -> None:
    """422 for options valid by themselves but not for that method, before the job is queued."""
    try:
        options.check_method(method)
    except IdentificationError as e:
        raise HTTPException(422, f"invalid options: {e}") from None


@router.post("/api/identifications", status_code=status.HTTP_202_ACCEPTED,
             responses={404: {"description": "a trial id or options.base_model_id names nothing stored"},
                        429: {"description": "the job queue is full"},
                        422: {"description": "invalid options, a trial listed twice, or fitted and held out"}})
def create_identification(body: IdentificationCreate, request: Request,
                          role: Role = Depends(require_instructor)):
    st = request.app.state
    for field, ids in (("trial_ids", body.trial_ids), ("held_out_trial_ids", body.held_out_trial_ids)):
        missing = [t for t in ids if st.trials.get(t) is None]
        if missing:
            raise HTTPException(404, f"{field}: unknown trial id(s) {missing[:10]} (GET /api/trials lists "
                                     "the stored ones)")
        if len(set(ids)) != len(ids):
            raise HTTPException(422, f"{field} lists a trial twice")
    both = sorted(set(body.trial_ids) & set(body.held_out_trial_ids))
    if both:
        raise HTTPException(422, f"trial(s) {both[:10]} are both fitted (trial_ids) and held out "
                                 "(held_out_trial_ids): a held-out trial must not be fitted")
    base = body.options.base_model_id
    if base is not None and st.models.get(base) is None:
        raise HTTPException(404, f"options.base_model_id: unknown model {base!r}")
    check_options(body.options, body.method)
    try:
        job = st.jobs.submit(body.trial_ids, body.method, body.options, body.held_out_trial_ids)
    except QueueFull as e:
        return JSONResponse({"detail": str(e)}, status_code=429, headers={"Retry-After": "10"})
    return JSONResponse(job, status_code=202, headers={"Location": f"/api/identifications/{job['id']}"})


@router.get("/api/identifications", responses={200: {"headers": PAGE_HEADERS}})
def list_identifications(request: Request, response: Response, role: Role = Depends(require_any),
                         p: Page = Depends(page)) -> list[dict]:
    """The identification jobs, newest first, a page at a time (``?limit=``, ``?offset=``)."""
    jobs = request.app.state.jobs
    return paged_query(jobs.list, jobs.count(), p, request, response)


def _job(request: Request, job_id: str) -> dict:
    job = request.app.state.jobs.get(job_id)
    if job is None:
        raise HTTPException(404, f"no identification job with id {job_id!r}")
    return job


@router.get("/api/identifications/{job_id}")
def get_identification(job_id: str, request: Request, role: Role = Depends(require_any)) -> dict:
    return _job(request, job_id)


@router.post("/api/identifications/{job_id}/cancel", responses={409: {"description": "the job has ended"}})
def cancel_identification(job_id: str, request: Request, role: Role = Depends(require_instructor)) -> dict:
    _job(request, job_id)
    try:
        return request.app.state.jobs.cancel(job_id)
    except JobStateError as e:
        raise HTTPException(409, str(e)) from None
    except KeyError:
        raise HTTPException(404, f"no identification job with id {job_id!r}") from None


@router.delete("/api/identifications/{job_id}", status_code=status.HTTP_204_NO_CONTENT,
               response_class=Response,
               responses={404: {"description": "no such job"},
                          409: {"description": "the job is queued or running: cancel it first"}})
def delete_identification(job_id: str, request: Request, role: Role = Depends(require_instructor)) -> Response:
    """Remove an ended job (done, failed or cancelled) from the store; the model it made stays."""
    try:
        request.app.state.jobs.delete(job_id)
    except KeyError:
        raise HTTPException(404, f"no identification job with id {job_id!r}") from None
    except JobStateError as e:
        raise HTTPException(409, str(e)) from None
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get("/api/identifications/{job_id}/events",
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "server-sent events: 'status' with the job JSON"}})
async def identification_events(job_id: str, request: Request, role: Role = Depends(require_reader)):
    jobs = request.app.state.jobs
    _job(request, job_id)
    token = jobs.subscribe(job_id, asyncio.get_running_loop())
    event = token[1]

    async def stream():
        last = None
        try:
            yield "retry: 2000\n\n"
            while True:
                job = jobs.get(job_id)
                if job is None:
                    yield 'event: error\ndata: {"detail": "the job is gone"}\n\n'
                    return
                text = json.dumps(job)
                if text != last:
                    last = text
                    yield f"event: status\ndata: {text}\n\n"
                if job["status"] in TERMINAL:
                    return
                try:
                    await asyncio.wait_for(event.wait(), KEEPALIVE_S)
                except asyncio.TimeoutError:
                    yield ": keepalive\n\n"
                event.clear()
                if await request.is_disconnected():
                    return
        finally:
            jobs.unsubscribe(job_id, token)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


@router.get("/identify", include_in_schema=False)
def identify_page():
    return FileResponse(STATIC / "identify.html", media_type=TYPES[".html"], headers=HEADERS)
