"""REST for trial logs: POST /api/trials (multipart, field ``file``), GET /api/trials,
GET /api/trials/{id}, GET /api/trials/{id}/file (the original bytes), DELETE /api/trials/{id}.

Roles: uploading and deleting need the instructor token; reading needs any token.

The upload is streamed: the body is read chunk by chunk, parsed with python-multipart's streaming
parser and written to a temporary file while it is counted, so a body over
``settings.max_upload_bytes`` gets 413 without being held in memory (a Content-Length over the cap
gets 413 before anything is read); a body of which nothing arrives for ``settings.upload_timeout_s``,
or that takes longer than ``settings.upload_max_s`` in all, gets 408 and its temporary file is
removed.  The file is flushed, fsynced and closed, then validated with ``sim.triallog.read_trial_log`` in
the trial store's parser process (never on the event loop, nor in a thread of the server: numpy's
parsing holds the GIL); a bad file gets 422 with the reader's row and column.
"""
from __future__ import annotations

import asyncio

from fastapi import APIRouter, Depends, HTTPException, Request, Response, status
from fastapi.responses import FileResponse, JSONResponse
from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import ClientDisconnect

from sim.triallog import TrialLogError

from ..core.auth import Role, require_any, require_instructor
from ..core.bodies import own_body_limits
from ..core.paging import PAGE_HEADERS, Page, page, paged_query
from .trials import TrialStore, TrialTooLarge, display_name, error_detail

router = APIRouter(prefix="/api", tags=["trials"])

MULTIPART_OVERHEAD = 64 * 1024      # headers and boundaries allowed above the file size cap
ID_PATTERN = r"^[0-9a-f]{16}$"

def trial_store(request: Request) -> TrialStore:
    return request.app.state.trials


class _BadUpload(Exception):
    def __init__(self, status_code: int, detail: str):
        self.status_code, self.detail = status_code, detail


async def body_chunks(receive, idle_s: float, total_s: float):
    """The request body's chunks as they arrive (``receive``: the ASGI receive callable).
    _BadUpload(408) when nothing arrives for ``idle_s`` or the whole body takes longer than
    ``total_s``; ClientDisconnect when the client goes away."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + total_s
    while True:
        left = deadline - loop.time()
        try:
            msg = await asyncio.wait_for(receive(), timeout=max(0.0, min(idle_s, left)))
        except asyncio.TimeoutError:
            if left <= idle_s:
                raise _BadUpload(408, f"the upload's body took longer than {total_s:g} s "
                                      "(ACV_UPLOAD_MAX_S); the upload was dropped") from None
            raise _BadUpload(408, f"no part of the upload's body arrived for {idle_s:g} s "
                                  "(ACV_UPLOAD_TIMEOUT_S); the upload was dropped") from None
        if msg["type"] == "http.disconnect":
            raise ClientDisconnect()
        if msg.get("body"):
            yield msg["body"]
        if not msg.get("more_body", False):
            return


async def receive_file(request: Request, ts: TrialStore, limit: int):
    """Stream the multipart body into a TrialUpload; returns (upload, filename)."""
    ctype, params = parse_options_header(request.headers.get("content-type", ""))
    if ctype != b"multipart/form-data":
        raise _BadUpload(415, "send the trial log as multipart/form-data with the field 'file'")
    boundary = params.get(b"boundary")
    if not boundary:
        raise _BadUpload(400, "the multipart Content-Type has no boundary")
    declared = request.headers.get("content-length")
    if declared is not None:
        try:
            n = int(declared)
        except ValueError:
            raise _BadUpload(400, "Content-Length is not a number") from None
        if n > limit + MULTIPART_OVERHEAD:
            raise _BadUpload(413, f"the upload ({n} bytes) is larger than the limit of {limit} bytes")
    upload = ts.new_upload(limit)
    st = {"headers": {}, "field": b"", "value": b"", "current": None, "name": None, "files": 0}

    def on_part_begin():
        st["headers"], st["current"] = {}, None

    def on_header_field(data, start, end):
        st["field"] += data[start:end]

    def on_header_value(data, start, end):
        st["value"] += data[start:end]

    def on_header_end():
        st["headers"][st["field"].lower()] = st["value"]
        st["field"], st["value"] = b"", b""

    def on_headers_finished():
        disp, opts = parse_options_header(st["headers"].get(b"content-disposition", b""))
        if opts.get(b"name") == b"file":
            st["files"] += 1
            if st["files"] > 1:
                raise _BadUpload(422, "one trial log per upload: the field 'file' appears twice")
            st["current"] = "file"
            st["name"] = opts.get(b"filename", b"upload.csv").decode("utf-8", "replace")
        else:
            st["current"] = "other"

    def on_part_data(data, start, end):
        if st["current"] == "file":
            upload.write(data[start:end])

    parser = MultipartParser(boundary, {"on_part_begin": on_part_begin, "on_header_field": on_header_field,
                                        "on_header_value": on_header_value, "on_header_end": on_header_end,
                                        "on_headers_finished": on_headers_finished,
                                        "on_part_data": on_part_data})
    total = 0
    cfg = request.app.state.settings
    try:
        async for chunk in body_chunks(request.receive, cfg.upload_timeout_s, cfg.upload_max_s):
            total += len(chunk)
            if total > limit + MULTIPART_OVERHEAD:
                raise TrialTooLarge(limit)
            parser.write(chunk)
        parser.finalize()
        if st["files"] == 0:
            raise _BadUpload(422, "the multipart body has no field 'file' (the trial log CSV)")
    except TrialTooLarge as e:
        upload.discard()
        raise _BadUpload(413, str(e)) from None
    except MultipartParseError as e:
        upload.discard()
        raise _BadUpload(400, f"malformed multipart body: {e}") from None
    except BaseException:
        upload.discard()
        raise
    return upload, display_name(st["name"])


UPLOAD_DOC = {"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {
    "type": "object", "required": ["file"],
    "properties": {"file": {"type": "string", "format": "binary",
                            "description": "the trial log (CSV, docs/trial-log-format.md)"}}}}}}}


@router.post("/trials", status_code=status.HTTP_201_CREATED, openapi_extra=UPLOAD_DOC,
             responses={408: {"description": "the body stopped arriving (ACV_UPLOAD_TIMEOUT_S) or took too "
                                             "long (ACV_UPLOAD_MAX_S); nothing is kept"},
                        409: {"description": "the store holds max_trials trials (ACV_MAX_TRIALS)"},
                        413: {"description": "over the upload size cap"},
                        422: {"description": "the file is not a valid trial log: detail, row, column"}})
@own_body_limits
async def upload_trial(request: Request, role: Role = Depends(require_instructor)):
    """Upload a trial log; 201 with {id, rows, duration_s, channels, warnings, ...}."""
    ts = trial_store(request)
    most = request.app.state.settings.max_trials
    if await asyncio.to_thread(ts.count) >= most:
        return JSONResponse({"detail": f"the store holds {most} trials, the most it keeps (ACV_MAX_TRIALS): "
                                       "delete some first (DELETE /api/trials/{id})"},
                            status_code=409, headers={"Connection": "close"})
    try:
        upload, filename = await receive_file(request, ts, request.app.state.settings.max_upload_bytes)
    except _BadUpload as e:
        close = {"Connection": "close"} if e.status_code == 408 else {}   # the rest of the body is not read
        return JSONResponse({"detail": e.detail}, status_code=e.status_code, headers=close)
    try:
        summary = await ts.validate(upload, filename)
    except TrialLogError as e:
        upload.discard()
        return JSONResponse(error_detail(e), status_code=422)
    except RuntimeError as e:
        upload.discard()
        return JSONResponse({"detail": str(e)}, status_code=503)
    except BaseException:
        upload.discard()
        raise
    rec = await asyncio.to_thread(ts.commit, upload, filename, summary)
    return JSONResponse(rec, status_code=201, headers={"Location": f"/api/trials/{rec['id']}"})


@router.get("/trials", responses={200: {"headers": PAGE_HEADERS}})
def list_trials(request: Request, response: Response, role: Role = Depends(require_any),
                p: Page = Depends(page)) -> list[dict]:
    """The stored trials, oldest first, a page at a time (``?limit=``, ``?offset=``)."""
    store = trial_store(request)
    return paged_query(lambda n, k: store.list(n, k), store.count(), p, request, response)


def _trial(request: Request, trial_id: str) -> dict:
    rec = trial_store(request).get(trial_id)
    if rec is None:
        raise HTTPException(404, f"no trial with id {trial_id!r}")
    return rec


@router.get("/trials/{trial_id}")
def get_trial(request: Request, trial_id: str, role: Role = Depends(require_any)) -> dict:
    return _trial(request, trial_id)


@router.get("/trials/{trial_id}/file", response_class=FileResponse,
            responses={200: {"content": {"text/csv": {}}, "description": "the original bytes"}})
def get_trial_file(request: Request, trial_id: str, role: Role = Depends(require_any)):
    rec = _trial(request, trial_id)
    path = trial_store(request).file_path(rec)
    if not path.is_file():
        raise HTTPException(404, f"the file of trial {trial_id!r} is missing")
    safe = rec["filename"].encode("ascii", "replace").decode().replace('"', "_").replace("?", "_")
    return FileResponse(path, media_type="text/csv; charset=utf-8",
                        headers={"Content-Disposition": f'attachment; filename="{safe}"',
                                 "X-Content-Type-Options": "nosniff"})


@router.delete("/trials/{trial_id}", status_code=status.HTTP_204_NO_CONTENT)
async def delete_trial(request: Request, trial_id: str, role: Role = Depends(require_instructor)) -> Response:
    if not await asyncio.to_thread(trial_store(request).delete, trial_id):
        raise HTTPException(404, f"no trial with id {trial_id!r}")
    return Response(status_code=204)
