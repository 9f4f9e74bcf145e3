"""Unit conversions and angle helpers.  SI inside; degrees and knots only at the edges."""
from __future__ import annotations

import math

import numpy as np

KNOT = 1852.0 / 3600.0  # m/s per knot
DEG = math.pi / 180.0   # rad per degree
G = 9.81                # m/s^2
RHO_AIR = 1.225         # kg/m^3
RHO_WATER = 1025.0      # kg/m^3


def kn_to_mps(kn):
    return kn * KNOT


def mps_to_kn(mps):
    return mps / KNOT


def wrap_pi(a):
    """Wrap an angle (rad) into (-pi, pi]; works on floats and arrays."""
    w = np.mod(np.asarray(a, dtype=float) + math.pi, 2.0 * math.pi) - math.pi
    w = np.where(w == -math.pi, math.pi, w)
    return float(w) if np.ndim(w) == 0 else w


def wrap_2pi(a):
    """Wrap an angle (rad) into [0, 2 pi)."""
    w = np.mod(np.asarray(a, dtype=float), 2.0 * math.pi)
    return float(w) if np.ndim(w) == 0 else w
