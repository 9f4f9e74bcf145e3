"""Service settings: defaults, then environment variables (ACV_*), then command-line options.

Every setting has an ``ACV_<NAME>`` environment variable (``ACV_PORT=9000``); the two role tokens
are ``ACV_TRAINEE_TOKEN`` and ``ACV_INSTRUCTOR_TOKEN``.  Handlers get the settings through the
``get_settings`` dependency (they live in ``app.state.settings``).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Literal, Mapping

from fastapi import Request
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

ENV_PREFIX = "ACV_"


class SettingsError(ValueError):
    """A setting from the environment or the command line is not valid."""


class Settings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    host: str = Field("127.0.0.1", description="address of the HTTP server (pages, REST, WebSocket)")
    port: int = Field(8000, ge=0, le=65535, description="HTTP port")
    viser_host: str | None = Field(None, description="address of the viser 3D view (default: host)")
    viser_port: int = Field(8081, ge=0, le=65535, description="port of the viser 3D view")
    viser: bool = Field(True, description="run the viser 3D view")
    data_dir: Path = Field(Path("./data"), description="SQLite database, tokens, stored files")
    physics_hz: float = Field(50.0, ge=1.0, le=1000.0, description="physics step rate [Hz]")
    stream_hz: float = Field(20.0, ge=0.5, le=100.0, description="state stream rate [Hz]")
    scene_hz: float = Field(20.0, ge=0.5, le=60.0, description="3D scene update rate [Hz]")
    predictor_hz: float = Field(1.0, ge=0.0, le=5.0, description="rate of the predictor messages (where each "
                                "watched craft will be in 30 and 60 s) [Hz]; 0: none")
    predictor_process: bool = Field(True, description="integrate the predictor in a worker process of its "
                                    "own (its own GIL: the event loop is not held up); else in a thread of the server")
    session_idle_s: float = Field(1800.0, ge=0.0, le=7 * 86400.0,
                                  description="a session without any WebSocket client for this long is ended "
                                              "(its track is kept for the debrief) [s]; 0: never")
    physics_process: bool = Field(True, description="run the real-time loop in a process of its own "
                                                    "(its own GIL); else in a thread of the server")
    physics_nice: int = Field(-10, ge=-20, le=19,
                              description="niceness change of the physics process (negative: a higher "
                                          "priority, granted only with CAP_SYS_NICE, e.g. as root; "
                                          "without it the process keeps its priority)")
    server_nice: int = Field(-10, ge=-20, le=19,
                             description="niceness change of the server process (its WebSocket and HTTP "
                                         "handling), at start; negative: a higher priority, granted only "
                                         "with CAP_SYS_NICE. Chromium raises its own GPU process (where "
                                         "software WebGL renders the 3D view) to niceness -8 when it may: "
                                         "a server at 0 then waits behind the renderer on a shared machine. "
                                         "The processes it starts inherit it; the identification workers "
                                         "run at an absolute niceness of 10 and SCHED_IDLE whatever it is)")
    physics_realtime: bool = Field(True, description="ask for real-time scheduling (SCHED_FIFO, priority 10) "
                                                     "of the physics process; granted only with CAP_SYS_NICE, "
                                                     "else it keeps normal scheduling")
    max_catchup_ticks: int = Field(10, ge=1, le=1000,
                                   description="late ticks run back to back before the loop skips ahead")
    trainee_token: str | None = Field(None, min_length=8, description="trainee bearer token (ACV_TRAINEE_TOKEN)")
    instructor_token: str | None = Field(None, min_length=8,
                                         description="instructor bearer token (ACV_INSTRUCTOR_TOKEN)")
    max_upload_bytes: int = Field(20 * 1024 * 1024, ge=1024, description="largest accepted upload [bytes]")
    upload_timeout_s: float = Field(30.0, gt=0.0, le=3600.0,
                                    description="longest silence while an upload's body arrives [s]: "
                                                "then 408 and the upload is dropped")
    upload_max_s: float = Field(600.0, gt=0.0, le=86400.0,
                                description="longest an upload's whole body may take to arrive [s]: "
                                            "then 408 and the upload is dropped")
    max_json_bytes: int = Field(
        256 * 1024, ge=1024, le=64 * 1024 * 1024,
        description="largest accepted request body other than a trial upload [bytes]: 413 beyond it, "
                    "before it is read when its Content-Length says so. 256 KiB: the largest valid "
                    "exercise definition (every list at its longest, every string at its longest) "
                    "is 105 KiB pretty-printed with 4 spaces (60 KiB compact), every other body a few KiB")
    json_body_timeout_s: float = Field(10.0, gt=0.0, le=600.0,
                                       description="longest a request body other than a trial upload may "
                                                   "take to arrive [s]: then 408 and the connection is closed "
                                                   "(256 KiB in 10 s is 26 KB/s)")
    max_bodies_per_client: int = Field(
        16, ge=1, le=100000,
        description="request bodies (JSON and uploads) arriving at once from one client address; more get "
                    "429 at once. Behind a proxy every client has the proxy's address")
    max_exercises: int = Field(100, ge=1, le=100000,
                               description="uploaded exercises kept at once (the shipped ones not counted); "
                                           "more get 409 until some are deleted. 100: with the shipped ones "
                                           "they fit in one page of GET /api/exercises (200), which the "
                                           "instructor page reads")
    max_trials: int = Field(1000, ge=1, le=1000000,
                            description="trial logs stored at once; more uploads get 409 until some are deleted "
                                        "(with max_upload_bytes: a bound of the trials' disk use)")
    ident_workers: int = Field(1, ge=1, le=16, description="identification jobs run at once (local worker processes; "
                                                            "with dask_scheduler: the cluster's worker threads)")
    ident_queue_size: int = Field(8, ge=1, le=1000,
                                  description="identification jobs waiting to run; more get 429")
    fmu_exports: int = Field(2, ge=1, le=16,
                             description="FMU exports (GET /api/models/{id}/fmu) built at once, each a C compile of "
                                         "about a second in a thread off the event loop; more get 429: the "
                                         "machine has two cores, shared with the real-time loop")
    ident_cancel_grace_s: float = Field(5.0, gt=0.0, le=600.0,
                                        description="a cancelled running job that has not stopped this long "
                                                    "after the cancel is ended: its local worker terminated, "
                                                    "its Dask task released")
    ident_function: str = Field("ident:identify", pattern=r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$",
                                description="identification entry point (module:function) the workers call")
    dask_scheduler: str | None = Field(
        None, pattern=r"^(tcp|tls|inproc|ws|wss)://[^\s]+$",
        description="address of a Dask scheduler (tcp://host:8786): identification jobs run on its "
                    "workers (pip install -e '.[cluster]') instead of local worker processes; at most "
                    "as many at once as the cluster has worker threads. Default: none, local processes")
    max_sessions: int = Field(500, ge=1, le=10000, description="most simulation sessions at once")
    max_sessions_per_trainee_token: int = Field(
        100, ge=0, le=10000,
        description="most sessions created with the trainee token at once (all trainees share it); "
                    "more get 429 until the instructor deletes some")
    instructor_reserved_sessions: int = Field(
        10, ge=0, le=10000,
        description="sessions only the instructor may create: the trainee token gets 429 when fewer "
                    "than this many slots of max_sessions are left (at most half of max_sessions)")
    track_s: float = Field(14400.0, ge=0.0, le=7 * 86400.0,
                           description="the longest a session's recording takes rows, in session time [s] "
                                       "(recorded to the store at 10 Hz; 0: no recording)")
    recordings_max_mb: float = Field(4096.0, gt=0.0, le=1 << 20,
                                     description="disk budget of all recordings [MiB]: beyond it no recording "
                                                 "takes more rows (each says so); delete recordings to free it")
    ws_max_message_bytes: int = Field(4096, ge=256, le=1 << 20,
                                      description="larger WebSocket messages close the connection (1009)")
    ws_max_rate_hz: float = Field(100.0, ge=1.0, le=10000.0,
                                  description="WebSocket frames a client may send per second, sustained "
                                              "(messages and protocol pings, before and after auth): "
                                              "more are dropped, and a client that keeps on is closed (1008)")
    ws_burst: int = Field(200, ge=1, le=100000, description="frames allowed in a burst above the rate")
    ws_max_per_client: int = Field(256, ge=1, le=100000,
                                   description="WebSocket connections open at once from one client address "
                                               "(counted from the moment they connect); more are closed (4429)")
    ws_max_per_session: int = Field(32, ge=1, le=10000,
                                    description="WebSocket clients on one session at once (steering and "
                                                "watching); more are closed (4429)")
    ws_auth_timeout_s: float = Field(10.0, gt=0.0, le=300.0,
                                     description="a WebSocket client not authenticated this long after "
                                                 "connecting is closed (4401)")
    switch_interval_s: float = Field(0.001, gt=0.0, le=0.1,
                                     description="Python thread switch interval (sys.setswitchinterval): "
                                                 "bounds how long the physics thread waits for the GIL")
    ws_compression: bool = Field(False, description="offer permessage-deflate on the WebSockets: state messages "
                                 "of a few hundred bytes, 20 a second a client, gain little from it, and "
                                 "compressing them costs the event loop CPU (off by default)")
    ws_impl: Literal["websockets", "websockets-sansio"] = Field(
        "websockets-sansio", description="uvicorn's WebSocket implementation")
    static_dir: Path | None = Field(None, description="the pages' directory (default: static/ beside app/)")
    public_url: str | None = Field(None, description="base URL printed in the page links (default from host/port)")
    print_tokens: bool = Field(False, description="print the page links with the role tokens at every start "
                                                  "(default: only when the tokens were just made)")

    @model_validator(mode="after")
    def _check(self):
        if self.viser and self.viser_port != 0 and self.viser_port == self.port and self.port != 0:
            raise ValueError("port and viser_port must differ")
        if self.stream_hz > self.physics_hz:
            raise ValueError("stream_hz cannot exceed physics_hz")
        return self

    @property
    def trainee_session_cap(self) -> int:
        """Most sessions there may be for the trainee token to create one: max_sessions less the
        instructor's reserve (the reserve is at most half of max_sessions)."""
        return self.max_sessions - min(self.instructor_reserved_sessions, self.max_sessions // 2)

    @property
    def viser_bind(self) -> str:
        return self.viser_host or self.host

    @property
    def db_path(self) -> Path:
        return self.data_dir / "acv.sqlite"


def _env_values(env: Mapping[str, str]) -> dict:
    out = {}
    for name in Settings.model_fields:
        key = ENV_PREFIX + name.upper()
        if key in env and env[key] != "":
            out[name] = env[key]
    for flag in ("viser", "print_tokens"):
        if flag in out:
            out[flag] = str(out[flag]).lower() not in ("0", "false", "no", "off")
    return out


def load_settings(overrides: Mapping | None = None, env: Mapping[str, str] | None = None) -> Settings:
    """Defaults < environment (ACV_*) < overrides (command-line options; None values ignored)."""
    values = _env_values(os.environ if env is None else env)
    values.update({k: v for k, v in (overrides or {}).items() if v is not None})
    try:
        return Settings(**values)
    except ValidationError as e:
        msgs = "; ".join(f"{'.'.join(map(str, err['loc'])) or 'settings'}: {err['msg']}" for err in e.errors())
        raise SettingsError(f"invalid settings: {msgs}") from None


def get_settings(request: Request) -> Settings:
    """FastAPI dependency: the running app's settings."""
    return request.app.state.settings
