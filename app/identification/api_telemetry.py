"""Telemetry streams over a WebSocket, and their REST routes (docs/protocol.md, "Telemetry").

WS  /ws/telemetry?token=<instructor token>: ``start`` -> ``started``; ``sample`` / ``samples``;
    ``estimate`` (server, once a second of stream time, at most every 0.5 s of wall time);
    ``error`` (a sample or message refused, naming it: the stream goes on); ``end`` -> ``ended``.
    The message rate is measured as the messages reach the socket (a receiver task), not when
    the handler gets to them.
GET /api/telemetry                  the streams with their state, paged (any role)
GET /api/telemetry/{stream_id}      one, with its estimate history and track (live view; ?since=)
POST /api/telemetry/{stream_id}/freeze   the current estimate as a model -> {"model_id"} (instructor)
POST /api/telemetry {"session_id", ...}  a training session as the source -> 201 the stream (instructor)
POST /api/telemetry/{stream_id}/end      end a stream (instructor)
POST /api/telemetry/{stream_id}/identify a batch identification of the ended stream's trial whose
                                         report compares the online estimate -> 202 the job (instructor)
"""
from __future__ import annotations

import asyncio
import json
import time

import math

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, WebSocket, WebSocketDisconnect, status
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from ident.online import SampleError, check_columns
from ident.options import StreamOptions, options_error_text

from ..core.auth import Role, require_any, require_instructor
from ..core.names import Name
from ..core.paging import PAGE_HEADERS, Page, page, set_headers
from ..training.protocol import CLOSE_POLICY, CLOSE_TOO_BIG, CLOSE_UNAUTHORIZED
from .telemetry import TelemetryHub

router = APIRouter(tags=["telemetry"])


def hub_of(app) -> TelemetryHub:
    st = app.state
    if getattr(st, "telemetry", None) is None:
        st.telemetry = TelemetryHub(st.store, st.trials, st.models)
    return st.telemetry


@router.get("/api/telemetry", responses={200: {"headers": PAGE_HEADERS}})
def list_streams(request: Request, response: Response, p: Page = Depends(page),
                 role: Role = Depends(require_any)) -> list[dict]:
    """The streams (running ones live, ended ones from the store), newest first, with their
    state and latest estimate; paged (``limit``, ``offset``; X-Total-Count, Link)."""
    hub = hub_of(request.app)
    total = hub.count()
    set_headers(response, request, p, total)
    return hub.page(p.limit, p.offset) if p.offset < total else []


@router.get("/api/telemetry/{stream_id}", responses={404: {"description": "no such stream"}})
def get_stream(stream_id: str, request: Request, role: Role = Depends(require_any),
               since: float | None = Query(None, description="stream time [s]: only the history and track "
                                                             "after it (what a poller has not had yet)")) -> dict:
    """One stream with its estimate history, track and advice (the live view polls it with
    ``since``, the stream time of the last estimate it has)."""
    if since is not None and not math.isfinite(since):
        raise HTTPException(422, "since: must be a finite stream time in seconds")
    return _stream(request, stream_id).public(full=True, since=since)


@router.post("/api/telemetry/{stream_id}/freeze", responses={404: {"description": "no such stream"},
                                                             409: {"description": "no estimate yet"}})
def freeze_stream(stream_id: str, request: Request, role: Role = Depends(require_instructor)) -> dict:
    """Store the stream's current estimate as a model (covariance and provenance: stream, time)."""
    hub = hub_of(request.app)
    st = _stream(request, stream_id)
    _, base = request.app.state.sessions_models(st.base_model_id)
    try:
        mid = hub.freeze(st, base)
    except ValueError as e:
        raise HTTPException(409, str(e)) from None
    return {"model_id": mid, "t_s": st.frozen[-1]["t_s"]}


class SessionStream(BaseModel):
    """A training session streamed into an identification (its recording's rows at 10 Hz)."""
    model_config = ConfigDict(extra="forbid", strict=True)
    session_id: str = Field(min_length=1, max_length=64, description="a running session (GET /api/sessions)")
    name: Name(100, min_length=0) | None = Field(None, description="the stream's (and trial's) name")
    base_model_id: str | None = Field(None, max_length=100, description="the model the filter starts from "
                                                                     "(default 'default')")
    options: StreamOptions = Field(default_factory=StreamOptions,
                                   description="ident.options.StreamOptions: free, prior, filter settings")


def _stream(request: Request, stream_id: str):
    st = hub_of(request.app).get(stream_id)
    if st is None:
        raise HTTPException(404, f"no telemetry stream {stream_id[:40]!r}")
    return st


@router.post("/api/telemetry", status_code=status.HTTP_201_CREATED,
             responses={404: {"description": "no such session or base model"},
                        409: {"description": "the stream limit is reached, the session is already streamed, "
                                             "or the recordings are off"},
                        422: {"description": "invalid options or free coefficients not in the base model"}})
async def stream_session(body: SessionStream, request: Request, role: Role = Depends(require_instructor)):
    """Stream a running training session into an identification: its states at the trial-log
    rate (the recording's rows) feed the same filter and trial file as a data logger's samples;
    the stream ends with the session or POST /api/telemetry/{id}/end."""
    app = request.app
    hub = hub_of(app)
    sess = app.state.sessions.get(body.session_id)
    if sess is None:
        raise HTTPException(404, f"no session {body.session_id[:64]!r} (GET /api/sessions lists them)")
    if hub.running() >= hub.limits.max_streams:
        raise HTTPException(409, f"{hub.limits.max_streams} streams are running (the limit): end one first")
    name = body.name or f"session {getattr(sess, 'name', '') or body.session_id}"
    if not name.isprintable():
        raise HTTPException(422, "name must be printable")
    try:
        base_id, base = app.state.sessions_models(body.base_model_id or "default")
    except Exception as e:  # noqa: BLE001 - UnknownModel
        raise HTTPException(404, f"base_model_id: {e}") from None
    opts = body.options
    if opts.free:
        unknown = [n for n in opts.free if n not in base.coefficient_names]
        if unknown:
            raise HTTPException(422, f"options.free: coefficient(s) {unknown} are not in the base model {base_id!r}")
    from sim.modelfile import model_to_dict
    try:
        st = hub.open_session(body.session_id, name.replace(",", " "), base_id,
                              opts.model_dump(exclude_unset=True), model_to_dict(base))
    except RuntimeError as e:
        raise HTTPException(409, str(e)) from None
    return JSONResponse(st.public(), status_code=201, headers={"Location": f"/api/telemetry/{st.id}"})


@router.post("/api/telemetry/{stream_id}/end", responses={404: {"description": "no such stream"}})
def end_stream(stream_id: str, request: Request, role: Role = Depends(require_instructor)) -> dict:
    """End a running stream (its trial is complete up to its last sample); an ended one as is."""
    st = _stream(request, stream_id)
    if st.state == "running":
        hub_of(request.app).end(st, "ended")
        st.closed.wait(30.0)             # (a worker thread) until its process has filed the last samples
    return st.public()


@router.post("/api/telemetry/{stream_id}/identify", status_code=status.HTTP_202_ACCEPTED,
             responses={404: {"description": "no such stream"},
                        409: {"description": "the stream is still running, or has no estimate"},
                        429: {"description": "the job queue is full"}})
def identify_stream(stream_id: str, request: Request, role: Role = Depends(require_instructor)):
    """A batch identification (ekf) of the ended stream's stored trial, with the stream's base
    model, free coefficients, prior and filter settings; its report compares the online estimate
    (the stream's last) with the batch one."""
    from .jobs import JobOptions, QueueFull
    app = request.app
    st = _stream(request, stream_id)
    if st.state == "running":
        raise HTTPException(409, "the stream is still running: end it first")
    est = st.estimate
    if not est or est.get("t_s") is None:
        raise HTTPException(409, "the stream has no estimate to compare (no sample reached the filter)")
    base = None if st.base_model_id == "default" else st.base_model_id
    opts = JobOptions.model_validate({**st.options, "free": list(est["free"]), "base_model_id": base,
                                      "compare_online": {"stream_id": st.id, "t_s": est["t_s"],
                                                         "samples": est["samples"],
                                                         "coefficients": {n: {"value": c["value"], "std": c["std"]}
                                                                          for n, c in est["coefficients"].items()}}})
    try:
        job = app.state.jobs.submit([st.trial_id], "ekf", opts, [])
    except QueueFull as e:
        return JSONResponse({"detail": str(e)}, status_code=429, headers={"Retry-After": "10"})
    return JSONResponse(job, status_code=202, headers={"Location": f"/api/identifications/{job['id']}"})


class _Bucket:
    """A token bucket: ``rate`` a second, at most ``burst`` at once; ``take(t)`` charges one
    message that arrived at monotonic time ``t``; ``hold(s)``: ``s`` seconds in which the server,
    not the client, kept messages waiting (their credit is not capped by ``burst``)."""

    def __init__(self, rate: float, burst: float):
        self.rate, self.burst, self.level, self.t = rate, burst, burst, time.monotonic()
        self.held = 0.0                  # credit of the time the server kept messages waiting

    def take(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        self.level = min(self.burst, self.level + max(0.0, now - self.t) * self.rate)
        self.t = max(self.t, now)
        if self.level >= 1.0:
            self.level -= 1.0
            return True
        if self.held >= 1.0:
            self.held -= 1.0
            return True
        return False

    def hold(self, seconds: float) -> None:
        self.held = min(self.held + max(0.0, seconds) * self.rate, 60.0 * self.rate)


MAX_JSON_DEPTH = 20          # nesting of a message (a sample is 3 deep): deeper is refused, not parsed


def _depth_ok(text: str, limit: int = MAX_JSON_DEPTH) -> bool:
    """Whether the JSON text nests at most ``limit`` deep (brackets outside strings)."""
    if text.count("[") + text.count("{") <= limit:
        return True
    depth, in_str, esc = 0, False, False
    for ch in text:
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            if depth > limit:
                return False
        elif ch in "]}":
            depth -= 1
    return True


@router.websocket("/ws/telemetry")
async def telemetry_socket(websocket: WebSocket, token: str | None = None):
    app = websocket.app
    hub = hub_of(app)
    lim = hub.limits
    await websocket.accept()
    if app.state.tokens.role_of(token) is not Role.instructor:
        await websocket.close(CLOSE_UNAUTHORIZED, "the instructor token is needed (?token=)")
        return
    out: asyncio.Queue = asyncio.Queue(maxsize=1000)
    inbox: asyncio.Queue = asyncio.Queue(maxsize=max(4, int(2 * lim.max_messages_per_s)))
    st = None
    bucket = _Bucket(lim.max_messages_per_s, 2 * lim.max_messages_per_s)

    async def pump():
        while True:
            msg = await out.get()
            await websocket.send_text(msg if isinstance(msg, str) else json.dumps(msg))

    async def receive():
        """Every message as it reaches the socket, its rate measured then (not when the handler
        below gets to it: the filter starting, or the server busy, must not count against the
        client); the handler's backlog is bounded (inbox), and the time the receiver waits on it
        is the server's, not the client's."""
        try:
            while True:
                text = await websocket.receive_text()
                if len(text) > lim.max_message_bytes:
                    await inbox.put(("close", CLOSE_TOO_BIG, f"message over {lim.max_message_bytes} bytes"))
                    return
                if not bucket.take():
                    await inbox.put(("close", CLOSE_POLICY, f"more than {lim.max_messages_per_s:g} messages a second"))
                    return
                if inbox.full():
                    t_wait = time.monotonic()
                    await inbox.put(("text", text))
                    bucket.hold(time.monotonic() - t_wait)
                else:
                    inbox.put_nowait(("text", text))
        except WebSocketDisconnect:
            await inbox.put(("gone",))
        except Exception:  # noqa: BLE001 - a transport error: the connection is gone
            await inbox.put(("gone",))

    pump_task = asyncio.create_task(pump())
    recv_task = asyncio.create_task(receive())

    async def error(detail: str, **kw):
        await out.put({"type": "error", "detail": detail, **kw})

    try:
        while True:
            item = await inbox.get()
            if item[0] == "gone":
                break
            if item[0] == "close":
                await websocket.close(item[1], item[2])
                break
            text = item[1]
            if not _depth_ok(text):
                await error(f"not JSON this server takes: nested more than {MAX_JSON_DEPTH} deep")
                continue
            try:
                m = json.loads(text)
            except (ValueError, RecursionError):
                await error("not JSON")
                continue
            kind = m.get("type") if isinstance(m, dict) else None
            try:
                if st is None:
                    if kind != "start":
                        await error("the first message must be {\"type\": \"start\", \"name\", \"options\"}")
                        continue
                    st = await _start(app, hub, m, error)
                    if st is not None:
                        t_ready = time.monotonic()      # "started" once the filter process is up (bounded wait)
                        while st.estimate is None and st.filter_error is None and time.monotonic() - t_ready < 60.0:
                            await asyncio.sleep(0.05)
                        st.listeners.append(out)
                        await out.put({"type": "started", "stream_id": st.id, "trial_id": st.trial_id,
                                       "columns": list(st.columns)})
                    continue
                if st.state != "running" or st.ending:
                    await error("the stream has ended")
                    continue
                if kind in ("sample", "samples"):
                    await _samples(hub, st, m, kind, error)
                elif kind == "end":
                    hub.end(st, "ended")
                    t_end = time.monotonic() + 60.0          # every sample sent is in the trial (bounded wait)
                    while not st.closed.is_set() and time.monotonic() < t_end:
                        await asyncio.sleep(0.02)
                    await out.put({"type": "ended", "stream_id": st.id, "trial_id": st.trial_id,
                                   "samples": st.samples})
                    await _drain(st, out, timeout=30.0)
                    break
                else:
                    await error(f"unknown message type {str(kind)[:40]!r}; expected sample, samples or end")
            except (TypeError, ValueError, OverflowError, RecursionError, AttributeError, KeyError) as e:
                # a message of a shape the checks above did not foresee: said, and the stream goes on
                await error(f"message refused: {type(e).__name__}: {str(e)[:200]}")
    except WebSocketDisconnect:
        pass
    finally:
        recv_task.cancel()
        if st is not None:
            if st.state == "running":
                hub.end(st, "broken")
            if out in st.listeners:
                st.listeners.remove(out)
        try:
            await asyncio.wait_for(_flush(out), 2.0)
        except (asyncio.TimeoutError, Exception):  # noqa: BLE001
            pass
        pump_task.cancel()
        try:
            await websocket.close()
        except Exception:  # noqa: BLE001 - already closed
            pass


async def _samples(hub, st, m, kind, error) -> None:
    """A ``sample`` or ``samples`` message: its rows to the stream's process, which checks them
    (off the event loop: refused ones come back as errors naming them, by index)."""
    lim = hub.limits
    rows_in = [m] if kind == "sample" else m.get("rows")
    if not isinstance(rows_in, list):
        await error("samples: 'rows' must be a list", field="rows")
        return
    if len(rows_in) > lim.max_rows_per_message:
        await error(f"samples: at most {lim.max_rows_per_message} rows a message, got {len(rows_in)}", field="rows")
        return
    if rows_in:
        hub.add(st, rows_in)


async def _flush(out: asyncio.Queue):
    while not out.empty():
        await asyncio.sleep(0.02)


async def _drain(st, out, timeout: float):
    """After ``end``: wait (bounded) for the filter's last estimate to reach the client."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if st.estimate and st.estimate.get("samples") == st.samples:
            break
        if st.filter_error:
            break
        await asyncio.sleep(0.05)
    await _flush(out)


async def _start(app, hub, m, error):
    lim = hub.limits
    if hub.running() >= lim.max_streams:
        await error(f"{lim.max_streams} streams are running (the limit): end one first")
        return None
    name = m.get("name") or f"stream {time.strftime('%Y-%m-%d %H:%M:%S')}"
    if not isinstance(name, str) or len(name) > 100 or not name.isprintable():
        await error("start: 'name' must be a printable string of at most 100 characters")
        return None
    try:
        opts = StreamOptions.model_validate(m.get("options") or {})
    except Exception as e:  # noqa: BLE001 - pydantic's ValidationError
        await error("start: " + (options_error_text(e, known=StreamOptions.model_fields)
                                 if hasattr(e, "errors") else str(e)))
        return None
    base_id = m.get("base_model_id") or "default"
    try:
        base_id, base = app.state.sessions_models(base_id)
    except Exception as e:  # noqa: BLE001 - UnknownModel
        await error(f"start: {e}")
        return None
    try:
        cols = check_columns(m.get("columns") or ("time_s", "x_m", "y_m", "heading_deg", "u_mps", "v_mps",
                                                  "r_degps", "rudder_deg", "pitch_port", "pitch_stbd",
                                                  "bow_thruster", "wind_speed_mps", "wind_from_deg"))
    except SampleError as e:
        await error(f"start: {e}", field=e.field)
        return None
    if opts.free:
        unknown = [n for n in opts.free if n not in base.coefficient_names]
        if unknown:
            await error(f"start: free coefficient(s) {unknown} are not in the base model {base_id!r}")
            return None
    from sim.modelfile import model_to_dict
    return hub.open(name.replace(",", " "), base_id, opts.model_dump(exclude_unset=True), cols, model_to_dict(base))
