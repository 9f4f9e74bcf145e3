"""REST for exercises and the instructor's control of a running session (docs/protocol.md).

GET /api/exercises (any role; paged) -> [{id, name, briefing, source}]; GET /api/exercises/{id} (any role)
-> the definition (docs/exercises.md); POST /api/exercises (instructor) uploads one (strict schema:
a 422 names the field); DELETE /api/exercises/{id} (instructor, uploads only).
GET /api/sessions/{id}/score (any role, or the session's ?control=) -> {total, finished, objectives}.
POST /api/sessions/{id}/pause, /resume, /reset, /reposition (instructor): on any session, with or
without an exercise, in both loop modes; each tells the trainee (a ``notice`` message) and goes to
the recording as an event.
"""
from __future__ import annotations

import asyncio
import math
import secrets

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status
from pydantic import Field, model_validator

from sim.wind import WindScenario

from ..core.auth import Role, optional_role, require_any, require_instructor
from ..core.paging import PAGE_HEADERS, Page, page, paged_list
from .api_sessions import MAX_START_M, _Body, _session
from .exercises.schema import Exercise
from .exercises.service import ExerciseExists, notify, recording_event
from .sessions import UnknownModel

router = APIRouter(prefix="/api", tags=["exercises"])


def _service(request: Request):
    return request.app.state.exercises


@router.get("/exercises", responses={200: {"headers": PAGE_HEADERS}})
def list_exercises(request: Request, response: Response, role: Role = Depends(require_any),
                   p: Page = Depends(page)) -> list[dict]:
    """Every exercise, shipped ones first: ``{id, name, briefing, source}`` (source "shipped" or
    "uploaded"), a page at a time (``?limit=``, ``?offset=``)."""
    return paged_list(_service(request).list(), p, request, response)


@router.get("/exercises/{exercise_id}")
def get_exercise(exercise_id: str, request: Request, role: Role = Depends(require_any)) -> dict:
    """The definition (docs/exercises.md): ``start`` {x_m, y_m, heading_deg, speed_kn}, ``wind``,
    ``scenery``, ``objectives`` [{id, type, ...}] (a gate's ``a`` and ``b`` are [x_m, y_m])."""
    found = _service(request).get(exercise_id)
    if found is None:
        raise HTTPException(404, f"no exercise with id {exercise_id!r} (GET /api/exercises lists them)")
    ex, source = found
    return {**ex.model_dump(mode="json"), "source": source}


@router.post("/exercises", status_code=status.HTTP_201_CREATED,
             responses={409: {"description": "an exercise with that id exists (shipped or uploaded), or "
                                             "max_exercises are stored (ACV_MAX_EXERCISES)"}})
async def post_exercise(body: Exercise, request: Request, role: Role = Depends(require_instructor)) -> dict:
    """Upload an exercise definition (docs/exercises.md).  Its ``model_id``, when given, must be a
    stored model (422 otherwise)."""
    if body.model_id is not None:
        try:
            await asyncio.to_thread(request.app.state.sessions.model_resolver, body.model_id)
        except UnknownModel as e:
            raise HTTPException(422, f"invalid request: body.model_id: {e}") from None
    try:
        _service(request).add(body, request.app.state.settings.max_exercises)
    except ExerciseExists as e:
        raise HTTPException(409, str(e)) from None
    return {**body.model_dump(mode="json"), "source": "uploaded"}


@router.delete("/exercises/{exercise_id}", status_code=status.HTTP_204_NO_CONTENT,
               responses={409: {"description": "a shipped exercise cannot be deleted"}})
def delete_exercise(exercise_id: str, request: Request, role: Role = Depends(require_instructor)) -> Response:
    svc = _service(request)
    if exercise_id in svc.library:
        raise HTTPException(409, f"exercise {exercise_id!r} is shipped with the product and cannot be deleted")
    if not svc.delete(exercise_id):
        raise HTTPException(404, f"no uploaded exercise with id {exercise_id!r}")
    return Response(status_code=204)


@router.get("/sessions/{session_id}/score",
            responses={401: {"description": "no valid role token and not the session's control token"}})
def get_score(session_id: str, request: Request,
              control: str | None = Query(None, max_length=200, description="the session's control token (the trainee page)"),
              definition: bool = Query(False, description="add the exercise's definition (the trainee page draws its "
                                                          "scenery with it)"),
              role: Role | None = Depends(optional_role)) -> dict:
    """The exercise's score: ``total`` 0..100 (a running total until ``finished``, then final),
    ``finished``, ``objectives`` [{id, type, label, status: pending|passed|failed, score, detail}]
    (rubric: docs/exercises.md).  404 when the session runs no exercise."""
    svc = _service(request)
    s = request.app.state.sessions.get(session_id)
    own = (s is not None and control is not None
           and secrets.compare_digest(control.encode(), s.control_token.encode()))
    if role is None and not own:
        raise HTTPException(401, "missing or invalid token (Authorization: Bearer <token>, ?token= or the "
                                 "session's ?control=)", headers={"WWW-Authenticate": "Bearer"})
    sc = svc.score(session_id)
    if sc is None:
        if s is None:
            _session(request, session_id)       # the 404 of an unknown or ended session
        raise HTTPException(404, f"session {session_id!r} runs no exercise: it has no score")
    out = {"session_id": session_id, **sc}
    ex = svc.exercise_of(session_id)
    if ex is not None:
        out["name"], out["briefing"] = ex.name, ex.briefing
        if definition:
            out["definition"] = ex.model_dump(mode="json")
    return out


# -- the instructor's control of a running session ---------------------------------------------
class Placement(_Body):
    x_m: float = Field(ge=-MAX_START_M, le=MAX_START_M, allow_inf_nan=False, description="north of the origin [m]")
    y_m: float = Field(ge=-MAX_START_M, le=MAX_START_M, allow_inf_nan=False, description="east of the origin [m]")
    heading_deg: float = Field(ge=0.0, le=360.0, allow_inf_nan=False, description="heading [deg from north, clockwise]")
    speed_kn: float = Field(ge=0.0, le=60.0, allow_inf_nan=False, description="speed ahead [kn]")

    @model_validator(mode="after")
    def _near_enough(self):
        if math.hypot(self.x_m, self.y_m) > MAX_START_M:
            raise ValueError(f"the position (x_m, y_m) must be at most {MAX_START_M:g} m from the origin")
        return self


def _control_out(s, request: Request, **extra) -> dict:
    ex = _service(request).exercise_of(s.id)
    return {"id": s.id, "paused": bool(getattr(s, "paused", False)), "t_s": round(float(s.t), 6),
            "exercise": ex.id if ex is not None else None, **extra}


def _pause(request: Request, session_id: str, paused: bool) -> dict:
    s = _session(request, session_id)
    request.app.state.sessions.pause(s.id, paused)
    kind = "pause" if paused else "resume"
    notify(request.app.state, s.id, kind, f"the instructor {kind}d the exercise")
    recording_event(request.app.state, s.id, s.t, kind, {})
    return _control_out(s, request)


@router.post("/sessions/{session_id}/pause")
def pause_session(session_id: str, request: Request, role: Role = Depends(require_instructor)) -> dict:
    """Stop the session's physics and clock (its state stands still; commands wait for the resume)."""
    return _pause(request, session_id, True)


@router.post("/sessions/{session_id}/resume")
def resume_session(session_id: str, request: Request, role: Role = Depends(require_instructor)) -> dict:
    return _pause(request, session_id, False)


@router.post("/sessions/{session_id}/reset")
async def reset_session(session_id: str, request: Request, role: Role = Depends(require_instructor)) -> dict:
    """Back to the start: the exercise's start state, wind (from its t = 0) and a new score; a session
    without an exercise goes back to its initial position, heading and speed (its wind stays).
    Controls to rudder 0 and the trim pitch.  The session clock goes on (it never runs backwards);
    the exercise's time starts again."""
    s = _session(request, session_id)
    svc = _service(request)
    ex = svc.exercise_of(s.id)
    if ex is not None:
        st = ex.start
        place = (st.x_m, st.y_m, st.heading_deg, st.speed_kn)
        wind = WindScenario.from_dict(ex.wind.model_dump())
    else:
        place = (s.x0_m, s.y0_m, s.heading_deg, s.speed_kn)
        wind = None
    mgr = request.app.state.sessions
    # finding the trim pitch runs the model a little: off the event loop (threaded mode)
    await asyncio.to_thread(mgr.place, s.id, *place, True, wind)
    if ex is not None:
        svc.restart(s)
    if wind is not None:
        request.app.state.store.update_session_wind(s.id, wind.to_dict())
    notify(request.app.state, s.id, "reset", "the instructor reset the craft to the start"
           + (" of the exercise" if ex is not None else ""))
    recording_event(request.app.state, s.id, s.t, "reset",
                    {"x_m": place[0], "y_m": place[1], "heading_deg": place[2], "speed_kn": place[3]})
    return _control_out(s, request, start={"x_m": place[0], "y_m": place[1], "heading_deg": place[2],
                                           "speed_kn": place[3]})


@router.post("/sessions/{session_id}/reposition")
def reposition_session(session_id: str, body: Placement, request: Request,
                       role: Role = Depends(require_instructor)) -> dict:
    """Move the craft: position, heading, speed ahead (no drift, no turn); the controls stay as they
    are; an exercise goes on (its time too)."""
    s = _session(request, session_id)
    request.app.state.sessions.place(s.id, body.x_m, body.y_m, body.heading_deg, body.speed_kn, False, None)
    notify(request.app.state, s.id, "reposition",
           f"the instructor moved the craft to {body.x_m:.0f} m N, {body.y_m:.0f} m E, heading "
           f"{body.heading_deg:03.0f}°, {body.speed_kn:g} kn")
    recording_event(request.app.state, s.id, s.t, "reposition", body.model_dump())
    return _control_out(s, request, position=body.model_dump())
