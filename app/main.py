"""The FastAPI application: ``create_app(settings)``.

The lifespan opens the store, loads (or makes) the role tokens, restores the accepted sessions,
starts the real-time loop and the viser 3D scene, prints the page links, and stops them all in
reverse order.  Live objects are in ``app.state``: settings, store, tokens, sessions (a
RemoteSessions mirror of the physics process, or with --physics-thread the SessionManager),
hub (StateHub), loop (the RemoteSessions again, or the RealtimeLoop), scene (Scene or None),
recordings (Recordings: every session recorded into the store, fed with the same frames or ticks
as the hub).
"""
from __future__ import annotations

import asyncio
import importlib.metadata
import logging
import time
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi_offline import FastAPIOffline
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from .core.auth import load_or_create_tokens
from .core.csp import ContentSecurityPolicy
from .core.openapi import allowed_methods, install_openapi
from .training.physics_process import RemoteSessions
from .training.recordings import Recordings
from .training.realtime import RealtimeLoop
from .training.sessions import SessionError, SessionLimit, SessionManager, UnknownModel
from .core.settings import Settings, load_settings
from .core.store import Store
from .identification.trials import TrialStore
from .identification.models_store import ModelStore
from .identification.jobs import JobManager
from .training.streaming import StateHub
from .training.session_service import end_session

log = logging.getLogger("acv")

VERSION = importlib.metadata.version("acv-trainer")      # pyproject.toml's, as installed


def page_links(settings: Settings, tokens, viser_port: int | None, with_tokens: bool = True) -> dict:
    """The pages' links, with their role token in ``?token=`` (or without: ``with_tokens=False``)."""
    base = settings.public_url or f"http://{_display_host(settings.host)}:{settings.port}"
    q = (lambda t: f"?token={t}") if with_tokens else (lambda t: "")
    links = {"trainee": f"{base}/trainee{q(tokens.trainee)}",
             "instructor": f"{base}/instructor{q(tokens.instructor)}",
             "identify": f"{base}/identify{q(tokens.instructor)}",
             "recordings": f"{base}/recordings{q(tokens.instructor)}",
             "api_docs": f"{base}/docs"}
    if viser_port:
        links["viewer"] = f"http://{_display_host(settings.viser_bind)}:{viser_port}/"
    return links


def _display_host(host: str) -> str:
    return "127.0.0.1" if host in ("0.0.0.0", "", "::") else host


def print_banner(settings: Settings, tokens, viser_port: int | None, restored: int = 0) -> None:
    """The start-up lines: the page links.  They carry the role tokens only when the tokens were
    just made (first start) or with --print-tokens (ACV_PRINT_TOKENS=1); otherwise the links come
    without them and a line says where the tokens are, so that logs of later starts hold none."""
    from .core.auth import TOKENS_FILE
    with_tokens = tokens.source == "generated" or settings.print_tokens
    links = page_links(settings, tokens, viser_port, with_tokens)
    print("ACV trainer is running" + (f" ({restored} sessions restored)" if restored else ""), flush=True)
    for k, label in (("trainee", "Trainee page   "), ("instructor", "Instructor page"),
                     ("identify", "Identification "), ("recordings", "Recordings     "),
                     ("viewer", "3D view        "), ("api_docs", "API docs       ")):
        if k in links:
            print(f"  {label} {links[k]}", flush=True)
    path = settings.data_dir / TOKENS_FILE
    if tokens.source == "generated":
        print(f"  (new tokens made and kept in {path})", flush=True)
    elif not with_tokens:
        where = ("ACV_TRAINEE_TOKEN / ACV_INSTRUCTOR_TOKEN" if tokens.source == "environment"
                 else f"{path}" + (" and the environment" if settings.trainee_token or settings.instructor_token
                                   else ""))
        print(f"  (open a page with ?token=<token>: the tokens are in {where}; "
              f"--print-tokens prints the links with them)", flush=True)


def restore_sessions(store: Store, manager: SessionManager, recordings: Recordings | None = None) -> int:
    """Recreate the sessions the store holds (fresh initial state; the live state is not kept).
    Only max_sessions applies: the trainee token's limits refuse new sessions, not kept ones."""
    from sim.wind import WindScenario
    n = 0
    for rec in store.list_sessions():
        try:
            s = manager.create(rec["name"], rec["model_id"], rec["speed_kn"], rec["heading_deg"],
                               WindScenario.from_dict(rec["wind"]), session_id=rec["id"],
                               control_token=rec["control_token"], created_at=rec["created_at"],
                               x_m=rec.get("x_m", 0.0), y_m=rec.get("y_m", 0.0))
            s.created_by = rec.get("created_by") or "instructor"
            if recordings is not None:
                recordings.start(s, rec.get("exercise"), meta={"restored": True})
            n += 1
        except (SessionError, ValueError, TypeError) as e:
            log.warning("session %s not restored: %s", rec["id"], e)
    return n


async def end_idle_sessions(app, period_s: float | None = None) -> None:
    """Every period, end the sessions that have had no WebSocket client for ``session_idle_s``
    (counted from the last client leaving, or from the start for one nobody joined)."""
    st = app.state
    idle = st.settings.session_idle_s
    period_s = period_s or max(0.5, min(30.0, idle / 4))
    started = time.time()
    while True:
        await asyncio.sleep(period_s)
        try:
            now = time.time()
            for s in st.sessions.list():
                since = max(started, s.created_at)
                if st.hub.idle_s(s.id, now, since) >= idle:
                    rec = end_session(app, s.id, f"no client for {idle:g} s: the session was ended "
                                                 f"(its track is kept for the debrief)")
                    if rec is not None:
                        log.warning("session %s ended: no client for %g s", s.id, idle)
        except Exception:   # noqa: BLE001 -- keep watching
            log.exception("ending idle sessions failed")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or load_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        store = Store(settings.db_path)
        tokens = load_or_create_tokens(settings)
        # C2: trial and model stores, identification jobs (app/identification/trials.py, models_store.py, jobs.py)
        trials, models = TrialStore(store, settings.data_dir), ModelStore(store, settings.data_dir)
        trials.cleanup()
        models.cleanup()
        jobs = JobManager(store, trials, models, settings)
        app.state.trials, app.state.models, app.state.jobs = trials, models, jobs
        app.state.sessions_models = models.resolver()       # model id -> (id, model): telemetry's base models
        from .identification.telemetry import TelemetryHub
        telemetry = app.state.telemetry = TelemetryHub(store, trials, models)   # issue 15: live streams
        hub = StateHub(asyncio.get_running_loop(), settings.physics_hz, settings.stream_hz)
        # the recordings write through a connection of their own (WAL: readers never wait on them)
        recordings = Recordings(Store(settings.db_path), settings.track_s,
                                int(settings.recordings_max_mb * 2**20))
        recordings.close_unfinished()
        telemetry.recordings = recordings                   # a training session as a stream's source
        telemetry.close_unfinished()                        # streams a crash left open

        def on_frame(frame):
            recordings.on_frame(frame)
            hub.on_frame(frame)

        def on_tick(tick, sessions):
            recordings.on_tick(tick, sessions)
            hub.on_tick(tick, sessions)

        if settings.physics_process:        # the loop in a process of its own (the default)
            manager = loop = RemoteSessions(settings, model_resolver=models.resolver(),
                                            on_frame=on_frame)
        else:                               # the loop in a thread of this process
            manager = SessionManager(dt=1.0 / settings.physics_hz, max_sessions=settings.max_sessions,
                                     model_resolver=models.resolver(),
                                     trainee_limit=settings.max_sessions_per_trainee_token,
                                     trainee_cap=settings.trainee_session_cap)
            loop = RealtimeLoop(manager, settings.physics_hz, on_tick=on_tick,
                                max_catchup=settings.max_catchup_ticks,
                                switch_interval_s=settings.switch_interval_s)
        app.state.store, app.state.tokens, app.state.sessions = store, tokens, manager
        app.state.hub, app.state.loop, app.state.started = hub, loop, time.time()
        app.state.recordings = recordings
        app.state.scene = None
        app.state.ended = {}              # session id -> record of a session ended for want of clients
        from .training.predictor import Predictor, PredictorWorker
        predictor = Predictor(manager, hub, settings.predictor_hz,
                              worker=PredictorWorker() if settings.predictor_process else None)
        app.state.predictor = predictor
        restored = restore_sessions(store, manager, recordings)
        recordings.start_writer()
        from .training.exercises.service import ExerciseService
        exercises = app.state.exercises = ExerciseService(app.state)     # issue 13: exercises and scores
        exercises.restore()
        scene = reaper = None
        try:
            if settings.viser:
                from .training.scene import Scene
                scene = Scene(manager, settings)
                scene.exercises = exercises           # their scenery in the 3D view
                scene.start()
                app.state.scene = scene
            loop.start()
            predictor.start()
            exercises.start()
            reaper = asyncio.create_task(end_idle_sessions(app)) if settings.session_idle_s > 0 else None
            jobs.start()
            print_banner(settings, tokens, scene.port if scene else None, restored)
            yield
        finally:
            if reaper is not None:
                reaper.cancel()
            predictor.stop()
            exercises.stop()
            telemetry.shutdown()
            jobs.stop()
            loop.stop()
            recordings.stop()
            recordings.store.close()
            if scene is not None:
                scene.stop()
            store.close()

    # /docs (Swagger UI) loads its script, style and icon from this server (fastapi-offline's
    # copies under /static-offline-docs/), not from a CDN: offline installations have API docs
    # too; validatorUrl None: no badge from the validator's host.  No /redoc: ReDoc's bundle
    # fetches its logo from its vendor's host, whatever is set.
    app = FastAPIOffline(title="ACV trainer", version=VERSION, lifespan=lifespan, redoc_url=None,
                         swagger_ui_parameters={"validatorUrl": None},
                         description="Real-time ACV training simulator: sessions, wind scenarios, live 3D "
                                     "view. Bearer tokens: trainee or instructor.")
    app.state.settings = settings
    app.add_middleware(ContentSecurityPolicy)      # every HTML answer (app/core/csp.py)
    from .core.bodies import BodyGuard
    app.add_middleware(BodyGuard)       # issue 22: the token before the body; bodies capped and timed
    install_error_handlers(app)
    include_routers(app)

    @app.get("/redoc", include_in_schema=False)
    def no_redoc() -> None:
        """No ReDoc (above): a 404 that says where the API docs are, for whoever types the
        address FastAPI usually serves them at (issue 23.13)."""
        raise StarletteHTTPException(404, "no ReDoc here (its bundle loads its logo from its vendor's host, "
                                          "and this service works offline): the API docs are at /docs, "
                                          "the schema at /openapi.json")

    install_openapi(app)
    return app


def include_routers(app: FastAPI) -> None:
    """Every router of the service, in one place (C2: add trials, identifications, models)."""
    from .core import api_health, pages
    from .identification import api_identifications, api_models, api_telemetry, api_trials
    from .training import api_exercises, api_recordings, api_sessions, viewer, ws
    app.include_router(api_health.router)
    app.include_router(api_sessions.router)
    app.include_router(api_exercises.router)
    app.include_router(api_recordings.router)
    app.include_router(api_trials.router)
    app.include_router(api_identifications.router)
    app.include_router(api_models.router)
    app.include_router(api_telemetry.router)
    app.include_router(ws.router)
    app.include_router(pages.router)
    app.include_router(viewer.router)


def _printable(text: str) -> str:
    """Lone surrogates (a JSON "\\ud800" in a key) escaped, so the answer can be encoded."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def install_error_handlers(app: FastAPI) -> None:
    """Bad input gets a 4xx that says what and where; never a 500."""

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        errors = []
        for e in exc.errors():
            loc = [x if isinstance(x, int) else _printable(str(x))[:100] for x in e.get("loc", ())]
            errors.append({"loc": loc, "msg": _printable(str(e.get("msg")))[:500], "type": e.get("type")})
        where = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors)
        return JSONResponse({"detail": f"invalid request: {where}", "errors": errors}, status_code=422)

    @app.exception_handler(UnknownModel)
    async def _unknown_model(request: Request, exc: UnknownModel):
        return JSONResponse({"detail": str(exc)}, status_code=404)

    @app.exception_handler(SessionLimit)
    async def _session_limit(request: Request, exc: SessionLimit):
        return JSONResponse({"detail": str(exc)}, status_code=429)

    @app.exception_handler(SessionError)
    async def _session_error(request: Request, exc: SessionError):
        return JSONResponse({"detail": str(exc)}, status_code=409)

    @app.exception_handler(ValueError)
    async def _value_error(request: Request, exc: ValueError):
        return JSONResponse({"detail": f"invalid value: {exc}"}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        headers = dict(getattr(exc, "headers", None) or {})
        detail = exc.detail
        if exc.status_code == 405:       # Allow: every method of the path, not just one route's
            allow = allowed_methods(app, request.url.path)
            headers["Allow"] = ", ".join(allow)
            detail = f"{request.method} is not allowed on {request.url.path} (allowed: {', '.join(allow)})"
        return JSONResponse({"detail": detail}, status_code=exc.status_code, headers=headers or None)
