"""Names and order of the state, control and wind vectors: the only place they are fixed.

State  (6): x [m, north], y [m, east], psi [rad, heading from north, clockwise],
            u [m/s, surge, forward], v [m/s, sway, starboard], r [rad/s, yaw rate, clockwise].
Control(4): delta [rad, rudder, positive turns the craft to starboard],
            tau_p, tau_s [-, port and starboard propeller pitch in -1..1],
            bow [-, bow thruster in -1..1, positive pushes the bow to starboard].
Wind   (2): speed [m/s], from [rad, direction the wind comes from, from north, clockwise].
"""
from __future__ import annotations

from types import SimpleNamespace

STATE_NAMES = ("x", "y", "psi", "u", "v", "r")
CONTROL_NAMES = ("delta", "tau_p", "tau_s", "bow")
WIND_NAMES = ("speed", "from")

S = SimpleNamespace(**{n: i for i, n in enumerate(STATE_NAMES)})
C = SimpleNamespace(**{n: i for i, n in enumerate(CONTROL_NAMES)})
NX, NC, NW = len(STATE_NAMES), len(CONTROL_NAMES), len(WIND_NAMES)
