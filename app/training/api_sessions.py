"""REST for simulation sessions and wind scenarios.

POST /api/sessions (any role) -> 201 {id, control_token, ...}; GET /api/sessions (each with
``wind``: the scenario as applied, ``wind_now``: its mean wind now, ``wind_to_come``: the events
not yet run);
GET /api/sessions/{id}; GET /api/sessions/{id}/track.csv (the session's recorded track as a trial
log; a role token, by header or ``?token=``, or the session's own control token as ``?control=``);
DELETE /api/sessions/{id} (instructor); PUT /api/sessions/{id}/wind and PUT /api/wind (all sessions) (instructor); POST /api/sessions/{id}/scenario and POST /api/scenario
(timed events, instructor).  Accepted sessions and their wind are kept in the store.
"""
from __future__ import annotations

import asyncio
import math
import secrets
from typing import Annotated, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from sim.wind import WindEvent, WindScenario

from ..core.auth import Role, optional_role, require_any, require_instructor
from ..core.names import Name
from ..core.paging import PAGE_HEADERS, Page, page, paged_list
from .exercises.service import notify
from .protocol import state_dict
from .session_service import end_session
from .sessions import Session

router = APIRouter(prefix="/api", tags=["sessions"])


def integral(v):
    """JSON Schema's integer includes 3.0: take an integral float as that int (a bool, a string or
    3.5 still fail the strict int check)."""
    return int(v) if isinstance(v, float) and v.is_integer() and abs(v) < 2 ** 63 else v


class _Body(BaseModel):
    """A request body: unknown fields refused, JSON types strict (no boolean or string as a number)."""
    model_config = ConfigDict(extra="forbid", strict=True)


MAX_START_M = 100_000.0     # a start position at most 100 km from the origin


class SessionCreate(_Body):
    model_id: str | None = Field(None, min_length=1, max_length=64, description="stored model id (default model if omitted)")
    name: Name(40) | None = Field(None, description="shown on the pages (app/core/names.py: no control, bidi "
                                                    "or zero-width characters, no < or >)")
    speed_kn: float = Field(30.0, ge=0.0, le=60.0, allow_inf_nan=False, description="initial speed [kn]")
    heading_deg: float = Field(0.0, ge=0.0, le=360.0, allow_inf_nan=False, description="initial heading [deg from north]")
    x_m: float = Field(0.0, ge=-MAX_START_M, le=MAX_START_M, allow_inf_nan=False,
                       description="start position north of the origin [m]")
    y_m: float = Field(0.0, ge=-MAX_START_M, le=MAX_START_M, allow_inf_nan=False,
                       description="start position east of the origin [m]")
    exercise: str | None = Field(None, min_length=1, max_length=40,
                                 description="an exercise id (GET /api/exercises): its start, wind and model; "
                                             "then leave out model_id, speed_kn, heading_deg, x_m and y_m")

    @model_validator(mode="after")
    def _near_enough(self):
        if math.hypot(self.x_m, self.y_m) > MAX_START_M:
            raise ValueError(f"the start position (x_m, y_m) must be at most {MAX_START_M:g} m from the origin")
        clash = sorted({"model_id", "speed_kn", "heading_deg", "x_m", "y_m"} & self.model_fields_set)
        if self.exercise is not None and clash:
            raise ValueError(f"exercise: the exercise gives the start, wind and model; leave out {', '.join(clash)}")
        return self


class Wind(_Body):
    speed_mps: float = Field(ge=0.0, le=40.0, allow_inf_nan=False, description="mean wind speed [m/s]")
    from_deg: float = Field(ge=0.0, le=360.0, allow_inf_nan=False, description="direction it blows from [deg, from north, clockwise]")
    gust_speed_mps: float = Field(0.0, ge=0.0, le=20.0, allow_inf_nan=False, description="gust speed bound +- [m/s]")
    gust_dir_deg: float = Field(0.0, ge=0.0, le=90.0, allow_inf_nan=False, description="gust direction bound +- [deg]")
    gust_tau_s: float = Field(5.0, gt=0.0, le=600.0, allow_inf_nan=False, description="gust filter time constant [s]")
    seed: Annotated[int, BeforeValidator(integral)] = Field(0, ge=0, le=2**31 - 1,
                                                            description="seed of the gusts (an integer)")

    def scenario(self, events: tuple = ()) -> WindScenario:
        return WindScenario(self.speed_mps, self.from_deg, self.gust_speed_mps, self.gust_dir_deg,
                            self.gust_tau_s, self.seed, events)


class WindEventIn(_Body):
    after_s: float = Field(ge=0.0, le=86400.0, allow_inf_nan=False, description="seconds after the scenario is applied")
    kind: Literal["step", "ramp"] = "step"
    ramp_s: float = Field(0.0, ge=0.0, le=3600.0, allow_inf_nan=False, description="ramp duration [s] (kind ramp)")
    speed_mps: float = Field(ge=0.0, le=40.0, allow_inf_nan=False)
    from_deg: float = Field(ge=0.0, le=360.0, allow_inf_nan=False)
    gust_speed_mps: float | None = Field(None, ge=0.0, le=20.0, allow_inf_nan=False)
    gust_dir_deg: float | None = Field(None, ge=0.0, le=90.0, allow_inf_nan=False)


class Scenario(_Body):
    wind: Wind | None = Field(None, description="wind from now on (default: the current mean wind)")
    events: list[WindEventIn] = Field(default_factory=list, max_length=100)

    def scenario_for(self, current: WindScenario, t_rel: float) -> WindScenario:
        if self.wind is not None:
            base = self.wind
        else:
            spd, frm, gs, gd = current.mean_at(t_rel)
            base = Wind(speed_mps=spd, from_deg=math.degrees(frm) % 360.0, gust_speed_mps=gs,
                        gust_dir_deg=min(90.0, math.degrees(gd)), gust_tau_s=current.gust_tau_s,
                        seed=current.seed)
        ev = tuple(WindEvent(e.after_s, e.speed_mps, e.from_deg, e.kind, e.ramp_s, e.gust_speed_mps,
                             e.gust_dir_deg) for e in self.events)
        return base.scenario(ev)


def wind_now(w: WindScenario, t_rel: float) -> tuple[dict, list[dict]]:
    """The mean wind of scenario ``w`` at ``t_rel`` s after it was applied (its events so far
    included; the gusts are in the state's wind_speed_mps / wind_from_deg), and the events still
    to come: not started, or a ramp still under way."""
    spd, frm, gs, gd = w.mean_at(t_rel)
    now = {"speed_mps": round(spd, 3), "from_deg": round(math.degrees(frm) % 360.0, 3),
           "gust_speed_mps": round(gs, 3), "gust_dir_deg": round(math.degrees(gd), 3),
           "t_s": round(t_rel, 3)}
    to_come = []
    for e in w.events:
        end = e.t_s + (e.ramp_s if e.kind == "ramp" else 0.0)
        if end > t_rel or e.t_s > t_rel:
            to_come.append({"kind": e.kind, "speed_mps": e.speed_mps, "from_deg": e.from_deg,
                            "ramp_s": e.ramp_s, "starts_in_s": round(max(0.0, e.t_s - t_rel), 3),
                            "ends_in_s": round(end - t_rel, 3)})
    return now, to_come


def session_out(s: Session, request: Request, role: Role | None, with_token: bool = False) -> dict:
    hub = request.app.state.hub
    now, to_come = wind_now(s.wind, s.t - s.wind_t0)
    out = {"id": s.id, "name": s.name, "model_id": s.model_id, "created_at": s.created_at,
           "x_m": s.x0_m, "y_m": s.y0_m,
           "initial": {"speed_kn": s.speed_kn, "heading_deg": s.heading_deg, "x_m": s.x0_m, "y_m": s.y0_m},
           "created_by": s.created_by,
           "tick": s.tick, "t_s": round(s.t, 6), "wind": s.wind.to_dict(),
           "wind_now": now, "wind_to_come": to_come, "watchers": hub.watchers(s.id),
           "clients": hub.watchers(s.id), "controllers": hub.controllers(s.id),
           "idle_s": round(hub.idle_s(s.id, since=s.created_at), 1),
           "diverged": s.diverged, "state": state_dict(s.snapshot()),
           "ws_path": f"/ws/sessions/{s.id}", "paused": bool(getattr(s, "paused", False)),
           "exercise": _exercise_id(request, s.id)}
    if with_token or role is Role.instructor:
        out["control_token"] = s.control_token
    return out


def _exercise_id(request: Request, session_id: str) -> str | None:
    svc = getattr(request.app.state, "exercises", None)
    ex = svc.exercise_of(session_id) if svc is not None else None
    return ex.id if ex is not None else None


def _session(request: Request, session_id: str) -> Session:
    s = request.app.state.sessions.get(session_id)
    if s is None:
        ended = getattr(request.app.state, "ended", {}).get(session_id)
        if ended is not None:
            raise HTTPException(404, f"session {session_id!r} has ended ({ended['reason']}); its track is at "
                                     f"{ended['track_path']}")
        raise HTTPException(404, f"no session with id {session_id!r}")
    return s


def ended_out(rec: dict, role: Role | None) -> dict:
    out = {k: v for k, v in rec.items() if k != "control_token"}
    if role is Role.instructor:
        out["control_token"] = rec["control_token"]
    return out


@router.post("/sessions", status_code=status.HTTP_201_CREATED,
             responses={404: {"description": "no such model"},
                        409: {"description": "max_sessions sessions exist (ACV_MAX_SESSIONS)"},
                        429: {"description": "trainee token: it has max_sessions_per_trainee_token sessions "
                                             "(ACV_MAX_SESSIONS_PER_TRAINEE_TOKEN), or only the instructor's "
                                             "reserve is left (ACV_INSTRUCTOR_RESERVED_SESSIONS)"}})
async def create_session(body: SessionCreate, request: Request, role: Role = Depends(require_any)) -> dict:
    """A new session.  The instructor may create up to ``max_sessions``; the trainee token (shared by
    all trainees) at most ``max_sessions_per_trainee_token`` at once, and none in the last
    ``instructor_reserved_sessions`` slots (429)."""
    mgr = request.app.state.sessions
    ex = None
    if body.exercise is not None:           # the exercise's start, wind and model (app/training/exercises)
        found = request.app.state.exercises.get(body.exercise)
        if found is None:
            raise HTTPException(404, f"no exercise with id {body.exercise!r} (GET /api/exercises lists them)")
        ex = found[0]
        st = ex.start
        start = dict(model_id=ex.model_id, speed_kn=st.speed_kn, heading_deg=st.heading_deg, x_m=st.x_m,
                     y_m=st.y_m, wind=WindScenario.from_dict(ex.wind.model_dump()))
    else:
        start = dict(model_id=body.model_id, speed_kn=body.speed_kn, heading_deg=body.heading_deg,
                     x_m=body.x_m, y_m=body.y_m, wind=WindScenario())
    # Resolving a stored model and finding its trim may read files: keep it off the event loop.
    s = await asyncio.to_thread(lambda: mgr.create(body.name, start["model_id"], start["speed_kn"],
                                                   start["heading_deg"], start["wind"], created_by=role.value,
                                                   x_m=start["x_m"], y_m=start["y_m"]))
    try:
        request.app.state.store.insert_session(
            {"id": s.id, "name": s.name, "model_id": s.model_id, "control_token": s.control_token,
             "speed_kn": s.speed_kn, "heading_deg": s.heading_deg, "wind": s.wind.to_dict(),
             "created_at": s.created_at, "created_by": s.created_by, "x_m": s.x0_m, "y_m": s.y0_m})
        if ex is not None:
            request.app.state.exercises.attach(s, ex)
    except Exception:
        mgr.remove(s.id)
        request.app.state.store.delete_session(s.id)
        raise
    await asyncio.to_thread(request.app.state.recordings.start, s, ex.id if ex is not None else None)
    return session_out(s, request, role, with_token=True)


@router.get("/sessions", responses={200: {"headers": PAGE_HEADERS}})
def list_sessions(request: Request, response: Response, role: Role = Depends(require_any),
                  p: Page = Depends(page)) -> list[dict]:
    """The running sessions, oldest first, a page at a time (``?limit=``, ``?offset=``)."""
    return [session_out(s, request, role)
            for s in paged_list(request.app.state.sessions.list(), p, request, response)]


@router.get("/sessions/ended", responses={200: {"headers": PAGE_HEADERS}})
def list_ended_sessions(request: Request, response: Response, role: Role = Depends(require_any),
                        p: Page = Depends(page)) -> list[dict]:
    """Sessions ended for want of clients (setting session_idle_s) or deleted by the instructor,
    oldest first: their tracks stay readable at track_path for the debrief."""
    ended = list(getattr(request.app.state, "ended", {}).values())
    return [ended_out(r, role) for r in paged_list(ended, p, request, response)]


@router.get("/sessions/{session_id}")
def get_session(session_id: str, request: Request, role: Role = Depends(require_any)) -> dict:
    return session_out(_session(request, session_id), request, role)


@router.get("/sessions/{session_id}/track.csv", response_class=Response,
            responses={200: {"content": {"text/csv": {}}, "description": "a trial log (docs/trial-log-format.md)"},
                       401: {"description": "no valid role token and not the session's control token"},
                       404: {"description": "no such session"},
                       409: {"description": "recording is off, or fewer than 2 samples so far"}})
async def get_session_track(session_id: str, request: Request,
                            last_s: float | None = Query(None, gt=0.0, le=86400.0, allow_inf_nan=False,
                                                         description="only the last seconds of the track"),
                            control: str | None = Query(None, max_length=200,
                                                        description="the session's control token (the trainee page)"),
                            role: Role | None = Depends(optional_role)) -> Response:
    """The session's recorded track at 10 Hz (its latest recording, from its start or the last
    ``last_s`` seconds; the recording outlives the session: GET /api/recordings) in the trial-log
    format: state, actual controls and true wind; it can be uploaded as a trial (open-loop
    validation: its manoeuvre is not a zig-zag or a turning circle)."""
    s = request.app.state.sessions.get(session_id)
    ended = getattr(request.app.state, "ended", {}).get(session_id) if s is None else None
    token = s.control_token if s is not None else ended["control_token"] if ended else None
    own = (token is not None and control is not None
           and secrets.compare_digest(control.encode(), token.encode()))
    if role is None and not own:
        raise HTTPException(401, "missing or invalid token (Authorization: Bearer <token>, ?token= or the "
                                 "session's ?control=)", headers={"WWW-Authenticate": "Bearer"})
    if ended is not None:             # ended for want of clients: its track stays for the debrief
        name, model_id = ended["name"], ended["model_id"]
        speed_kn, heading_deg = ended["initial"]["speed_kn"], ended["initial"]["heading_deg"]
    else:
        s = _session(request, session_id)
        name, model_id, speed_kn, heading_deg = s.name, s.model_id, s.speed_kn, s.heading_deg
    rec = request.app.state.recordings
    if not rec.enabled:
        raise HTTPException(409, "recording is off (setting track_s = 0, ACV_TRACK_S)")
    meta = {"manoeuvre": f"training session {name}", "source": "acv-trainer session track",
            "session_id": session_id, "model_id": model_id, "initial_speed_kn": speed_kn,
            "initial_heading_deg": heading_deg}
    rid = await asyncio.to_thread(rec.latest_for_session, session_id)
    log = None if rid is None else await asyncio.to_thread(rec.to_trial_log, rid, {**meta, "recording_id": rid}, last_s)
    if log is None:
        raise HTTPException(409, f"session {session_id!r} has fewer than 2 recorded samples so far; try again in a moment")
    from .api_recordings import csv_response
    return csv_response(log, f"track-{session_id}.csv")


class ViewFollow(_Body):
    follow: str = Field(min_length=1, max_length=64, description="a session id, or '*' for every craft")


@router.put("/views/{view_id}")
def put_view(view_id: str, body: ViewFollow, request: Request) -> dict:
    """Point the 3D viewer opened with ``?view=VIEW_ID`` (in its WebSocket URL) at a session or
    at every craft ('*'), without reloading it.  No token: the viewer itself has none (it only
    shows), and the view id is the page's own random one.  404 when no such viewer is connected."""
    scene = request.app.state.scene
    if body.follow != "*" and request.app.state.sessions.get(body.follow) is None:
        raise HTTPException(404, f"no session with id {body.follow!r}")
    if scene is None or not scene.set_view(view_id, body.follow):
        raise HTTPException(404, f"no 3D viewer with view id {view_id!r} is connected")
    return {"view_id": view_id, "follow": body.follow}


@router.delete("/sessions/{session_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_session(session_id: str, request: Request, role: Role = Depends(require_instructor)) -> Response:
    # ended as an idle session is: its page, reconnecting with its control token, learns that it
    # has ended (4404) and makes a new one at once (issue 30)
    if end_session(request.app, session_id, "the session was deleted by the instructor") is None:
        raise HTTPException(404, f"no session with id {session_id!r}")
    return Response(status_code=204)


def _wind_text(w: WindScenario) -> str:
    t = f"{w.speed_mps:g} m/s from {w.from_deg:03.0f}°" if w.speed_mps > 0 else "calm"
    if w.events:
        t += f", then {len(w.events)} change(s) to come"
    return t


def _apply(request: Request, sessions: list[Session], make) -> list[dict]:
    store = request.app.state.store
    out = []
    with request.app.state.sessions.lock:
        for s in sessions:
            w = make(s)
            s.set_wind(w)
            out.append((s, w))
    rec = request.app.state.recordings
    for s, w in out:
        store.update_session_wind(s.id, w.to_dict())
        rec.event(s.id, s.t, "wind", w.to_dict())
        notify(request.app.state, s.id, "wind", f"the instructor changed the wind: {_wind_text(w)}")
    return [{"id": s.id, "wind": w.to_dict(), "applied_at_t_s": round(s.wind_t0, 6)} for s, w in out]


@router.put("/sessions/{session_id}/wind")
def put_session_wind(session_id: str, body: Wind, request: Request,
                     role: Role = Depends(require_instructor)) -> dict:
    return _apply(request, [_session(request, session_id)], lambda s: body.scenario())[0]


@router.put("/wind")
def put_wind_all(body: Wind, request: Request, role: Role = Depends(require_instructor)) -> dict:
    applied = _apply(request, request.app.state.sessions.list(), lambda s: body.scenario())
    return {"sessions": len(applied), "wind": body.scenario().to_dict()}


@router.post("/sessions/{session_id}/scenario")
def post_session_scenario(session_id: str, body: Scenario, request: Request,
                          role: Role = Depends(require_instructor)) -> dict:
    s = _session(request, session_id)
    return _apply(request, [s], lambda s: body.scenario_for(s.wind, s.t - s.wind_t0))[0]


@router.post("/scenario")
def post_scenario_all(body: Scenario, request: Request, role: Role = Depends(require_instructor)) -> dict:
    applied = _apply(request, request.app.state.sessions.list(),
                     lambda s: body.scenario_for(s.wind, s.t - s.wind_t0))
    return {"sessions": len(applied), "applied": applied}
