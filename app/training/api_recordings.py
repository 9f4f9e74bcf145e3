"""REST for recordings: every session, recorded from start to end (app/training/recordings.py).

GET /api/recordings (any role; ``?session_id=``, ``?exercise=``, paged) -> [{id, session_id, name,
exercise, started_at, ended_at, duration_s, rows, score, running, ...}];
GET /api/recordings/{id}; GET /api/recordings/{id}/events (commands, instructor actions, score
events; paged, ``?kind=``); GET /api/recordings/{id}/track.csv (a trial log that acv-ident reads);
GET /api/recordings/{id}/debrief.html (one self-contained file; ``?download=true`` as an attachment);
track.csv and debrief.html take the token as ``?token=`` too (links);
GET /api/recordings/{id}/track.json (columns for replay, SI units, at most ``?max_rows=`` rows (20,000 by
default: a longer track is decimated), ``?step=`` keeps every n-th row, ``?from_s=``/``?to_s=`` a window);
DELETE /api/recordings/{id} (instructor; 409 while its session runs: end the session first).
"""
from __future__ import annotations

import asyncio
import json
import math

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status
from fastapi.responses import StreamingResponse

from sim.triallog import iter_trial_log_csv

from ..core.auth import Role, require_any, require_instructor, require_reader
from ..core.csp import DOCUMENT_POLICY
from ..core.paging import PAGE_HEADERS, Page, page, set_headers
from .recorder import COLUMNS

router = APIRouter(prefix="/api", tags=["recordings"])


def _recording(request: Request, recording_id: str) -> dict:
    r = request.app.state.recordings.get(recording_id)
    if r is None:
        raise HTTPException(404, f"no recording with id {recording_id!r}")
    return r


@router.get("/recordings", responses={200: {"headers": PAGE_HEADERS}})
def list_recordings(request: Request, response: Response, role: Role = Depends(require_any),
                    p: Page = Depends(page),
                    session_id: str | None = Query(None, min_length=1, max_length=64),
                    exercise: str | None = Query(None, min_length=1, max_length=64)) -> list[dict]:
    """Every recording, oldest first (running ones too: they grow as their session runs)."""
    items, total = request.app.state.recordings.list(p.limit, p.offset, session_id, exercise)
    set_headers(response, request, p, total)
    return items


@router.get("/recordings/{recording_id}")
def get_recording(recording_id: str, request: Request, role: Role = Depends(require_any)) -> dict:
    return _recording(request, recording_id)


@router.get("/recordings/{recording_id}/events", responses={200: {"headers": PAGE_HEADERS}})
def get_recording_events(recording_id: str, request: Request, response: Response,
                         role: Role = Depends(require_any), p: Page = Depends(page),
                         kind: str | None = Query(None, min_length=1, max_length=32,
                                                  description="only events of this kind (command, wind, ...)"),
                         exclude: str | None = Query(None, min_length=1, max_length=32,
                                                     description="every kind but this one (e.g. command)")) -> list[dict]:
    """The recording's events in order: {t_s (session time), wall, kind, data}; commands are
    coalesced to one event per 0.1 s (``data.n`` commands merged, the last values kept)."""
    _recording(request, recording_id)
    items, total = request.app.state.recordings.events(recording_id, p.limit, p.offset, kind, exclude)
    set_headers(response, request, p, total)
    return items


def _meta(r: dict) -> dict:
    ini = r["meta"].get("initial", {})
    return {"manoeuvre": f"training session {r['name']}", "source": "acv-trainer recording",
            "recording_id": r["id"], "session_id": r["session_id"], "model_id": r["model_id"],
            **({"exercise": r["exercise"]} if r["exercise"] else {}),
            **({"initial_speed_kn": ini["speed_kn"], "initial_heading_deg": ini["heading_deg"]} if ini else {})}


def csv_response(log, filename: str) -> StreamingResponse:
    """A trial log as a streamed CSV answer: its text made a piece at a time in the threadpool
    (StreamingResponse runs a plain iterator there), never all at once nor on the event loop."""
    return StreamingResponse(iter_trial_log_csv(log, CSV_ROWS_PER_PIECE), media_type="text/csv; charset=utf-8",
                             headers={"Content-Disposition": f'attachment; filename="{filename}"'})


CSV_ROWS_PER_PIECE = 5000       # rows of CSV text made and sent at a time (about 450 KB)


@router.get("/recordings/{recording_id}/track.csv", response_class=Response,
            responses={200: {"content": {"text/csv": {}}, "description": "a trial log (docs/trial-log-format.md)"},
                       409: {"description": "fewer than 2 samples recorded"}})
async def get_recording_track(recording_id: str, request: Request, role: Role = Depends(require_reader),
                              last_s: float | None = Query(None, gt=0.0, le=7 * 86400.0, allow_inf_nan=False,
                                                           description="only the last seconds of the track")) -> Response:
    """The recorded track at 10 Hz in the trial-log format: state, actual controls and true wind;
    it can be uploaded as a trial (POST /api/trials) and identified from.  Streamed."""
    r = _recording(request, recording_id)
    log = await asyncio.to_thread(request.app.state.recordings.to_trial_log, recording_id, _meta(r), last_s)
    if log is None:
        raise HTTPException(409, f"recording {recording_id!r} has fewer than 2 samples so far")
    return csv_response(log, f"recording-{recording_id}.csv")


TRACK_JSON_ROWS = 20_000        # track.json's rows by default: a 4 h recording (144,000 rows) decimated to 1 in 8
TRACK_JSON_MAX_ROWS = 200_000   # the most it gives (?max_rows=)

TRACK_JSON_SCHEMA = {"type": "object", "required": ["columns", "rows", "rows_total", "step", *COLUMNS],
                     "properties": {"columns": {"type": "array", "items": {"type": "string"}},
                                    "rows": {"type": "integer"}, "rows_total": {"type": "integer"},
                                    "step": {"type": "integer"},
                                    **{c: {"type": "array", "items": {"type": ["number", "null"]}} for c in COLUMNS}}}


def track_json(rec, recording_id: str, step: int, max_rows: int, from_s: float | None,
               to_s: float | None) -> bytes:
    """The track.json answer, encoded (in a worker thread: numpy and json, not the event loop)."""
    a = rec.array(recording_id)
    if len(a) and (from_s is not None or to_s is not None):
        t = a[:, 0]
        keep = np.ones(len(a), dtype=bool)
        if from_s is not None:
            keep &= t >= from_s - 1e-9
        if to_s is not None:
            keep &= t <= to_s + 1e-9
        a = a[keep]
    n = len(a)
    if n > max_rows:                         # decimated: every step-th row and the last one
        step = max(step, math.ceil((n - 1) / (max_rows - 1)))
    idx = np.arange(0, n, step)
    if n and idx[-1] != n - 1:
        idx = np.append(idx, n - 1) if len(idx) < max_rows else np.append(idx[:-1], n - 1)
    b = np.round(a[idx], 4)
    head = {"columns": list(COLUMNS), "rows": int(len(idx)), "rows_total": int(n), "step": int(step)}
    parts = [json.dumps(head, separators=(",", ":"))[:-1]]
    for k, c in enumerate(COLUMNS):
        col = b[:, k]
        finite = bool(np.all(np.isfinite(col)))
        pieces = []
        # json.dumps is one C call that keeps the GIL: a column of 144,000 numbers at once held the
        # event loop for hundreds of ms; JSON_PIECE numbers at a time let it in between
        for lo in range(0, len(col), JSON_PIECE):
            vals = col[lo:lo + JSON_PIECE].tolist()
            if not finite:
                vals = [v if math.isfinite(v) else None for v in vals]
            pieces.append(json.dumps(vals, separators=(",", ":"))[1:-1])
        parts.append(f',"{c}":[' + ",".join(p for p in pieces if p) + "]")
    return ("".join(parts) + "}").encode()


JSON_PIECE = 2000               # numbers encoded at a time by track_json (about 1 ms of the GIL each)


@router.get("/recordings/{recording_id}/track.json", response_class=Response,
            responses={200: {"content": {"application/json": {"schema": TRACK_JSON_SCHEMA}},
                             "description": "the columns of the track (decimated to max_rows rows)"}})
async def get_recording_track_json(
        recording_id: str, request: Request, role: Role = Depends(require_any),
        step: int = Query(1, ge=1, le=1000, description="keep every step-th row (at least; more when the "
                                                       "track has more than max_rows rows)"),
        max_rows: int = Query(TRACK_JSON_ROWS, ge=2, le=TRACK_JSON_MAX_ROWS,
                              description="at most this many rows: a longer track is decimated (every "
                                          "step-th row, the last one kept)"),
        from_s: float | None = Query(None, ge=0.0, le=1e9, allow_inf_nan=False,
                                     description="only the rows from this session time on [s]"),
        to_s: float | None = Query(None, ge=0.0, le=1e9, allow_inf_nan=False,
                                   description="only the rows up to this session time [s]")) -> Response:
    """The recorded track as columns, for replay: ``t`` [s], ``x``, ``y`` [m north, east], ``psi``
    [rad, continuous], ``u``, ``v`` [m/s], ``r`` [rad/s], ``rudder`` [rad], ``pitch_p``,
    ``pitch_s`` [-1..1], ``bow`` [-1..1], ``wind_speed`` [m/s], ``wind_from`` [rad]; ``rows`` in the
    answer, ``rows_total`` in the window asked for, ``step`` the decimation used.  Made and encoded
    off the event loop."""
    _recording(request, recording_id)
    body = await asyncio.to_thread(track_json, request.app.state.recordings, recording_id, step, max_rows,
                                   from_s, to_s)
    return Response(body, media_type="application/json")


MAX_DEBRIEF_EVENTS = 5000


def _exercise_definition(request: Request, exercise_id: str | None) -> dict | None:
    """The exercise's definition as a dict, when the service knows it (for the scenery)."""
    lib = getattr(request.app.state, "exercises", None)
    if not exercise_id or lib is None or not hasattr(lib, "get"):
        return None
    try:
        d = lib.get(exercise_id)
        if isinstance(d, tuple):            # ExerciseService.get: (definition, "shipped" | "uploaded")
            d = d[0]
    except Exception:       # noqa: BLE001 -- an exercise deleted since: the debrief without scenery
        return None
    return d.model_dump() if hasattr(d, "model_dump") else d if isinstance(d, dict) else None


@router.get("/recordings/{recording_id}/debrief.html", response_class=Response,
            responses={200: {"content": {"text/html": {}}, "description": "a self-contained HTML file"}})
async def get_recording_debrief(recording_id: str, request: Request, role: Role = Depends(require_reader),
                                download: bool = Query(False, description="as an attachment (a file to keep)")) -> Response:
    """The debrief: the track over the scenery, speed, heading and course, drift, rudder, pitch and
    bow thruster against time, the instructor's actions, the objectives and the score; one HTML
    file with inline SVG, no script and no link out."""
    from .debrief import debrief_html
    r = _recording(request, recording_id)
    rec = request.app.state.recordings
    a = await asyncio.to_thread(rec.array, recording_id)
    events, _ = await asyncio.to_thread(rec.events, recording_id, MAX_DEBRIEF_EVENTS, 0, None, "command")
    n_cmd = await asyncio.to_thread(rec.command_count, recording_id)
    text = await asyncio.to_thread(debrief_html, r, a, events, _exercise_definition(request, r["exercise"]), n_cmd)
    headers = {"Content-Disposition": f'attachment; filename="debrief-{recording_id}.html"'} if download else {}
    headers["Content-Security-Policy"] = DOCUMENT_POLICY      # no script in a debrief (app/core/csp.py)
    return Response(text, media_type="text/html; charset=utf-8", headers=headers)


@router.delete("/recordings/{recording_id}", status_code=status.HTTP_204_NO_CONTENT,
               responses={409: {"description": "its session is still running"}})
def delete_recording(recording_id: str, request: Request, role: Role = Depends(require_instructor)) -> Response:
    """Delete a recording for good (the pages ask first).  Not while its session runs."""
    r = _recording(request, recording_id)
    rec = request.app.state.recordings
    if rec.running(recording_id):
        raise HTTPException(409, f"recording {recording_id!r} is still being recorded: end its session "
                                 f"{r['session_id']!r} first")
    rec.delete(recording_id)
    return Response(status_code=204)
