"""The envelope fit: least squares of the MMG regressors (seed structure) to the physics
model's forces over the operating envelope.  It is the initial guess of
``python -m ident.make_default``, which makes the default model file through identification.

    python -m sim.fit_default [--out envelope_fit.json] [--samples 20000] [--seed 0]

The envelope: speed 2-24 m/s, drift within +-40 deg, yaw rate within +-5 deg/s, wind
0-12 m/s from any direction, rudder within +-30 deg, pitch 0-1 (with differential) and
bow thruster within +-1 (speed from 0 m/s); 80 % of the samples in the operating region (11-22 m/s, drift
mostly within +-15 deg, yaw rate within +-2 deg/s, rudder within +-15 deg), where the
polynomial MMG terms cannot follow the whole hump curve anyway.  The propulsion forces are known to both models and are taken out
before the fit; each equation's rows are scaled by its force scale.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import math

import numpy as np

from .mmg import COEFFICIENT_NAMES, MMGConstants, MMGModel
from .modelfile import DEFAULT_MODEL_PATH, save_model
from .physics import PhysicsModel


def envelope_samples(n: int, seed: int = 0, operating: float = 0.8):
    """n states, controls and winds over the envelope; a fraction ``operating`` of them in the
    operating region (speed 11-22 m/s, drift mostly within +-15 deg, yaw rate within +-2 deg/s,
    moderate rudder), the rest over the whole envelope (2-24 m/s, drift +-40 deg, +-5 deg/s)."""
    rng = np.random.default_rng(seed)
    op = rng.random(n) < operating
    V = np.where(op, rng.uniform(11.0, 22.0, n), rng.uniform(0.0, 24.0, n))
    beta = np.radians(np.where(op, np.clip(rng.normal(0, 8, n), -25, 25), rng.uniform(-40, 40, n)))
    u, v = V * np.cos(beta), -V * np.sin(beta)
    r = np.radians(np.where(op, rng.uniform(-2, 2, n), rng.uniform(-5, 5, n)))
    psi = rng.uniform(-math.pi, math.pi, n)
    X = np.array([np.zeros(n), np.zeros(n), psi, u, v, r])
    p = np.where(op, rng.uniform(0.4, 1.0, n), rng.uniform(0, 1, n))
    dp = rng.uniform(-0.2, 0.2, n)
    delta = np.radians(np.where(op, rng.uniform(-15, 15, n), rng.uniform(-30, 30, n)))
    C = np.array([delta, np.clip(p + dp, -1, 1), np.clip(p - dp, -1, 1),
                  rng.uniform(-1, 1, n) * (rng.random(n) < 0.3)])
    Wd = np.array([rng.uniform(0, 12, n) * (rng.random(n) < 0.7), rng.uniform(0, 2 * math.pi, n)])
    return X, C, Wd


EXCLUDED = ("N_Hbeta",)
"""Held at zero in the default fit: the physics model has no moment in the drift angle itself
(its drift moments grow with speed, ~V v), and a fitted N_Hbeta * beta keeps its full size at
any speed, so at rest the bow thruster's moment (+80 kN m) would be overpowered by
N_Hbeta * beta (beta -> +-90 deg as soon as the craft moves sideways) and the bow would turn
the wrong way.  Without it the fit's rms in N grows from 0.214 to 0.220 of the force scale."""


def fit(truth, n: int = 20000, seed: int = 0, constants: MMGConstants | None = None,
        excluded: tuple = EXCLUDED):
    const = constants or MMGConstants(mass=truth.params.mass, Iz=truth.params.Iz,
                                      propulsion=truth.params.propulsion)
    X, C, Wd = envelope_samples(n, seed)
    base = MMGModel(np.zeros(len(COEFFICIENT_NAMES)), const)
    Phi, F0 = base.regressor_batch(X, C, Wd)                    # (3, n_theta, N), (3, N)
    F = truth.forces_batch(X, C, Wd)[0]
    y = F - F0
    scale = np.sqrt(np.mean(y ** 2, axis=1))                  # per-equation force scale
    unknown = set(excluded) - set(COEFFICIENT_NAMES)
    if unknown:
        raise ValueError(f"cannot exclude unknown coefficient(s) {sorted(unknown)}")
    keep = np.array([nm not in excluded for nm in COEFFICIENT_NAMES])
    A = np.concatenate([Phi[i].T / scale[i] for i in range(3)])[:, keep]
    b = np.concatenate([y[i] / scale[i] for i in range(3)])
    col = np.linalg.norm(A, axis=0)
    col[col == 0] = 1.0
    sol, *_ = np.linalg.lstsq(A / col, b, rcond=None)
    theta = np.zeros(len(COEFFICIENT_NAMES))
    theta[keep] = sol / col
    res = y - np.einsum("enk,n->ek", Phi, theta)
    rms = np.sqrt(np.mean(res ** 2, axis=1))
    V = np.hypot(X[3], X[4])
    op = (V >= 11.0) & (V <= 22.0) & (np.abs(np.arctan2(-X[4], X[3])) <= math.radians(15))
    rms_op = np.sqrt(np.mean(res[:, op] ** 2, axis=1))
    scale_op = np.sqrt(np.mean(y[:, op] ** 2, axis=1))
    return MMGModel(theta, const, name="default-mmg"), {
        "rms_residual_N": rms.tolist(), "force_scale_N": scale.tolist(),
        "relative_rms": (rms / scale).tolist(),
        "relative_rms_operating": (rms_op / scale_op).tolist(),
        "excluded_zero": list(excluded),
        "note": "X, Y in N, N in N m; operating: 11-22 m/s, |drift| <= 15 deg"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="envelope_fit.json",
                    help=f"model file to write (default envelope_fit.json; the default model {DEFAULT_MODEL_PATH.name} "
                         "is made by python -m ident.make_default)")
    ap.add_argument("--samples", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--exclude", default=",".join(EXCLUDED),
                    help="coefficients held at zero, comma-separated (default %(default)s; '' for none)")
    a = ap.parse_args(argv)
    excluded = tuple(x.strip() for x in a.exclude.split(",") if x.strip())
    model, stats = fit(PhysicsModel(), a.samples, a.seed, excluded=excluded)
    prov = {"method": "least squares of MMG regressors to physics-model forces over the envelope",
            "command": "python -m sim.fit_default", "truth": "lcac-physics-v1 (default parameters)",
            "samples": a.samples, "seed": a.seed, **stats,
            "date": _dt.date.today().isoformat()}
    save_model(model, a.out, prov)
    print(f"wrote {a.out}; rms residual X, Y, N = " + ", ".join(f"{v:.4g}" for v in stats["rms_residual_N"])
          + " (force scale " + ", ".join(f"{v:.4g}" for v in stats["force_scale_N"]) + "); relative "
          + ", ".join(f"{v:.3f}" for v in stats["relative_rms"]) + "; in the operating region "
          + ", ".join(f"{v:.3f}" for v in stats["relative_rms_operating"]))


if __name__ == "__main__":
    main()
