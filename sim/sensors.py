"""Where the sensors sit: moving a measurement from a sensor's place on the craft to the CG.

The models' state is at the centre of gravity (docs/model.md, section 1).  A GNSS antenna or a
speed log sits elsewhere: at ``(fwd, stbd)`` metres from the CG in the body axes (forward, to
starboard).  With the heading psi (clockwise from north) and the yaw rate r (clockwise):

    antenna position   x_a = x + fwd cos(psi) - stbd sin(psi)
                       y_a = y + fwd sin(psi) + stbd cos(psi)
    sensor velocity    u_a = u - r stbd,   v_a = v + r fwd      (body axes)

(a point ahead of the CG moves to starboard when the craft turns to starboard).  The trial-log
reader applies the inverses when a log's metadata give ``gnss_offset_m`` or
``velocity_offset_m`` (docs/trial-log-format.md); these functions are pure and vectorised.
"""
from __future__ import annotations

import numpy as np

MAX_OFFSET_M = 100.0       # a sensor further than this from the CG is a unit slip, not a craft


def sensor_position(x, y, psi, fwd: float, stbd: float):
    """(x_a, y_a) of a point at (fwd, stbd) [m, body axes] from the CG at (x, y) with heading psi."""
    c, s = np.cos(psi), np.sin(psi)
    return x + fwd * c - stbd * s, y + fwd * s + stbd * c


def cg_position(x_a, y_a, psi, fwd: float, stbd: float):
    """(x, y) of the CG from the position (x_a, y_a) of a point at (fwd, stbd) [m, body axes]."""
    c, s = np.cos(psi), np.sin(psi)
    return x_a - (fwd * c - stbd * s), y_a - (fwd * s + stbd * c)


def sensor_velocity(u, v, r, fwd: float, stbd: float):
    """(u_a, v_a) [m/s, body axes] of a point at (fwd, stbd) from the CG's (u, v) and the yaw rate r."""
    return u - r * stbd, v + r * fwd


def cg_velocity(u_a, v_a, r, fwd: float, stbd: float):
    """(u, v) of the CG from the velocity (u_a, v_a) measured at (fwd, stbd) and the yaw rate r."""
    return u_a + r * stbd, v_a - r * fwd
