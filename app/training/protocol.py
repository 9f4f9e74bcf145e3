"""The WebSocket protocol of /ws/sessions/{id}: one pydantic model per message.

Version ``PROTOCOL_VERSION``; documented in docs/protocol.md.  Degrees, knots and the pitch and
thruster settings (-1..1) at this edge; SI inside.  Heading is 0-360 deg from north, clockwise.
"""
from __future__ import annotations

import math
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from sim.units import DEG, KNOT

PROTOCOL_VERSION = 1

Setting = Annotated[float, Field(ge=-1.0, le=1.0, strict=True, allow_inf_nan=False)]


class _Msg(BaseModel):
    model_config = ConfigDict(extra="forbid")


# -- client -> server ---------------------------------------------------------------------
class AuthMessage(_Msg):
    """First message when the token is not in the URL (browsers cannot set WebSocket headers)."""
    type: Literal["auth"]
    token: str = Field(min_length=1, max_length=256)


class ClientHello(_Msg):
    """Optional: the client states the protocol version it speaks; a mismatch is an error."""
    type: Literal["hello"]
    protocol: int = Field(strict=True)


class CommandMessage(_Msg):
    """Any subset of the four controls; missing ones keep their current command.  Applied at
    the next physics tick.  ``seq`` (optional) comes back as ``ack_seq`` in the states."""
    type: Literal["command"]
    seq: int | None = Field(None, ge=0, le=2**53, strict=True)
    rudder_deg: float | None = Field(None, ge=-30.0, le=30.0, strict=True, allow_inf_nan=False,
                                     description="rudder [deg], + turns to starboard")
    pitch_port: Setting | None = None
    pitch_stbd: Setting | None = None
    bow_thruster: Setting | None = Field(None, description="+ pushes the bow to starboard")

    def si_values(self) -> dict:
        out = {}
        if self.rudder_deg is not None:
            out["rudder"] = self.rudder_deg * DEG
        if self.pitch_port is not None:
            out["pitch_port"] = self.pitch_port
        if self.pitch_stbd is not None:
            out["pitch_stbd"] = self.pitch_stbd
        if self.bow_thruster is not None:
            out["bow"] = self.bow_thruster
        return out


class PingMessage(_Msg):
    type: Literal["ping"]
    seq: int | None = Field(None, ge=0, le=2**53, strict=True)


ClientMessage = Annotated[Union[AuthMessage, ClientHello, CommandMessage, PingMessage],
                          Field(discriminator="type")]
client_message = TypeAdapter(ClientMessage)
CLIENT_TYPES = ("auth", "hello", "command", "ping")


# -- server -> client ---------------------------------------------------------------------
class ServerHello(_Msg):
    type: Literal["hello"] = "hello"
    protocol: int = PROTOCOL_VERSION
    server: str = "acv-trainer"
    session_id: str
    name: str
    role: Literal["control", "watch"]
    exercise: str | None = Field(None, description="the id of the exercise the session runs (GET /api/exercises), "
                                                   "null for a free session: the page asks for a score only then")
    physics_hz: float
    stream_hz: float


class StateMessage(_Msg):
    type: Literal["state"] = "state"
    session_id: str
    tick: int
    t_s: float
    x_m: float = Field(description="north of the origin")
    y_m: float = Field(description="east of the origin")
    heading_deg: float = Field(ge=0.0, lt=360.0, description="from north, clockwise")
    speed_kn: float
    u_mps: float
    v_mps: float
    r_degps: float
    drift_deg: float = Field(description="atan2(-v, u)")
    rudder_deg: float = Field(description="actual rudder angle")
    pitch_port: float
    pitch_stbd: float
    bow_thruster: float
    rudder_cmd_deg: float
    pitch_port_cmd: float
    pitch_stbd_cmd: float
    bow_thruster_cmd: float
    wind_speed_mps: float
    wind_from_deg: float = Field(ge=0.0, lt=360.0)
    ack_seq: int | None = Field(description="seq of the last command applied")
    cog_deg: float = Field(ge=0.0, lt=360.0, description="course over ground, 0-360 true: the direction "
                           "of the velocity over the ground (u, v turned into the earth frame)")
    sog_kn: float = Field(ge=0.0, description="speed over ground, hypot(u, v)")
    air_speed_kn: float = Field(ge=0.0, description="speed through the air, hypot(u_a, v_a) (docs/model.md)")
    apparent_wind_mps: float = Field(ge=0.0, description="apparent wind speed, hypot(u_a, v_a)")
    apparent_wind_rel_deg: float = Field(ge=-180.0, le=180.0, description="where the apparent wind comes "
                                         "from, relative to the bow, + starboard: atan2(v_a, u_a)")
    wind_rel_deg: float = Field(ge=-180.0, le=180.0, description="where the true wind comes from, relative "
                                "to the bow, + starboard")
    paused: bool = Field(False, description="the instructor paused the session: its clock and craft stand still")


class PredictedPoint(_Msg):
    t_ahead_s: float = Field(ge=0.0, description="seconds ahead of the state at t_s")
    x_m: float = Field(description="north of the origin")
    y_m: float = Field(description="east of the origin")
    heading_deg: float = Field(ge=0.0, lt=360.0)


class PredictorMessage(_Msg):
    """Where the craft will be if its controls stay as they are (app/training/predictor.py)."""
    type: Literal["predictor"] = "predictor"
    session_id: str
    t_s: float = Field(description="session time of the state it starts from")
    dt_s: float = Field(gt=0.0, description="spacing of the points")
    horizon_s: float = Field(ge=0.0, description="time of the last point ahead (60 s unless it diverged)")
    points: list[tuple[float, float]] = Field(description="[x_m, y_m] every dt_s from now (the first: now)")
    at_30s: PredictedPoint
    at_60s: PredictedPoint


class ErrorMessage(_Msg):
    type: Literal["error"] = "error"
    detail: str
    code: int = Field(400, description="HTTP-like: 400 bad message, 401, 403 read-only, 409 version, "
                                       "429 over the rate limit (messages dropped)")


class PongMessage(_Msg):
    type: Literal["pong"] = "pong"
    seq: int | None = None


class EndedMessage(_Msg):
    type: Literal["ended"] = "ended"
    detail: str


# WebSocket close codes used by the server.
CLOSE_NORMAL = 1000
CLOSE_POLICY = 1008          # flooding
CLOSE_TOO_BIG = 1009         # message over the size limit
CLOSE_UNAUTHORIZED = 4401    # no or bad token (or no auth message in time)
CLOSE_NOT_FOUND = 4404       # no such session
CLOSE_ENDED = 4410           # the session was deleted
CLOSE_TOO_MANY = 4429        # too many connections from this address, or clients on this session


_R2D = 180.0 / math.pi


def _deg360(a: float) -> float:
    d = math.degrees(a) % 360.0
    return 0.0 if d >= 360.0 else d


def _wrap180(d: float) -> float:
    d = (d + 180.0) % 360.0 - 180.0
    return 180.0 if d == -180.0 else d


def derived(snap: dict) -> tuple:
    """(cog_deg 0-360, sog [m/s], air speed [m/s], apparent wind from relative to the bow [deg,
    + starboard], true wind from relative to the bow [deg, + starboard]) of a snapshot.

    The model's u, v are the velocity over the ground in body axes (x' = u cos psi - v sin psi,
    y' = u sin psi + v cos psi, docs/model.md section 2: there is no current), so the course over
    ground is psi + atan2(v, u) = psi - drift.  The air-relative velocity is u_a = u + V_w
    cos(psi_w - psi), v_a = v + V_w sin(psi_w - psi) (docs/model.md section 1)."""
    psi, u, v = snap["psi"], snap["u"], snap["v"]
    ws, wf = snap["wind"]
    vn = u * math.cos(psi) - v * math.sin(psi)
    ve = u * math.sin(psi) + v * math.cos(psi)
    sog = math.hypot(vn, ve)
    cog = (math.atan2(ve, vn) * _R2D) % 360.0 if sog > 1e-9 else (psi * _R2D) % 360.0
    if cog >= 359.99995:
        cog = 0.0
    rel = wf - psi
    ua, va = u + ws * math.cos(rel), v + ws * math.sin(rel)
    air = math.hypot(ua, va)
    app = math.atan2(va, ua) * _R2D if air > 1e-9 else 0.0
    return cog, sog, air, app, _wrap180(rel * _R2D)


def state_dict(snap: dict) -> dict:
    """A StateMessage as a dict from a Session.snapshot() (SI -> edge units), rounded."""
    act, cmd, (ws, wf) = snap["act"], snap["cmd"], snap["wind"]
    r6 = lambda v: round(float(v), 6)  # noqa: E731
    return {"type": "state", "session_id": snap["id"], "tick": snap["tick"], "t_s": r6(snap["t"]),
            "x_m": r6(snap["x"]), "y_m": r6(snap["y"]), "heading_deg": r6(_deg360(snap["psi"])) % 360.0,
            "speed_kn": r6(snap["speed"] / KNOT), "u_mps": r6(snap["u"]), "v_mps": r6(snap["v"]),
            "r_degps": r6(math.degrees(snap["r"])), "drift_deg": r6(math.degrees(snap["drift"])),
            "rudder_deg": r6(math.degrees(act[0])), "pitch_port": r6(act[1]), "pitch_stbd": r6(act[2]),
            "bow_thruster": r6(act[3]), "rudder_cmd_deg": r6(math.degrees(cmd[0])),
            "pitch_port_cmd": r6(cmd[1]), "pitch_stbd_cmd": r6(cmd[2]), "bow_thruster_cmd": r6(cmd[3]),
            "wind_speed_mps": r6(ws), "wind_from_deg": r6(_deg360(wf)) % 360.0, "ack_seq": snap["ack_seq"],
            **_derived_dict(snap, r6), "paused": bool(snap.get("paused", False))}


def _derived_dict(snap: dict, r6) -> dict:
    cog, sog, air, app, rel = derived(snap)
    return {"cog_deg": r6(cog) % 360.0, "sog_kn": r6(sog / KNOT), "air_speed_kn": r6(air / KNOT),
            "apparent_wind_mps": r6(air), "apparent_wind_rel_deg": r6(app), "wind_rel_deg": r6(rel)}


_STATE_TEMPLATE = ('{"type":"state","session_id":"%s","tick":%d,"t_s":%.3f,"x_m":%.3f,"y_m":%.3f,'
                   '"heading_deg":%.4f,"speed_kn":%.4f,"u_mps":%.4f,"v_mps":%.4f,"r_degps":%.4f,'
                   '"drift_deg":%.4f,"rudder_deg":%.4f,"pitch_port":%.4f,"pitch_stbd":%.4f,'
                   '"bow_thruster":%.4f,"rudder_cmd_deg":%.4f,"pitch_port_cmd":%.4f,'
                   '"pitch_stbd_cmd":%.4f,"bow_thruster_cmd":%.4f,"wind_speed_mps":%.4f,'
                   '"wind_from_deg":%.4f,"ack_seq":%s,"cog_deg":%.4f,"sog_kn":%.4f,"air_speed_kn":%.4f,'
                   '"apparent_wind_mps":%.4f,"apparent_wind_rel_deg":%.4f,"wind_rel_deg":%.4f,"paused":%s}')


def encode_state(snap: dict) -> str:
    """The StateMessage JSON text of a snapshot (a fast path of json.dumps(state_dict(snap)):
    the same fields, fewer digits; session ids are hex, the numbers finite)."""
    act, cmd, (ws, wf) = snap["act"], snap["cmd"], snap["wind"]
    h = (snap["psi"] * _R2D) % 360.0
    wd = (wf * _R2D) % 360.0
    a = snap["ack_seq"]
    cog, sog, air, app, rel = derived(snap)
    return _STATE_TEMPLATE % (
        snap["id"], snap["tick"], snap["t"], snap["x"], snap["y"], 0.0 if h >= 359.99995 else h,
        snap["speed"] / KNOT, snap["u"], snap["v"], snap["r"] * _R2D, snap["drift"] * _R2D,
        act[0] * _R2D, act[1], act[2], act[3], cmd[0] * _R2D, cmd[1], cmd[2], cmd[3], ws,
        0.0 if wd >= 359.99995 else wd, "null" if a is None else str(int(a)),
        cog, sog / KNOT, air / KNOT, air, app, rel, "true" if snap.get("paused") else "false")
