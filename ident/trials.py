"""The standard trial sets of the identification studies, from any model, with or without noise.

- ``zigzag_set``: the seed's three calm zig-zags, 5/5, 15/15 and 25/25 at 30 kn (10 Hz logs).
- ``fit_set``: those three plus a 25 deg turning circle in a steady wind (10 m/s from 45 deg),
  which sweeps the apparent wind through every angle and so separates the aerodynamic terms
  from their hydrodynamic twins (see ident.identifiability).
- ``informative_set``: ``fit_set`` plus the extra trials ident.advice ranks best for it: the calm
  240 s identification input with pitch changes and (optionally) a 15/15 zig-zag in a 10 m/s
  crosswind; the first four trials get the same noise as ``fit_set`` with the same seed.
- ``held_out_set``: 10/10 and 20/20 zig-zags and a 20 deg turning circle, calm, never fitted.

Every trial is a ``sim.triallog.TrialLog`` whose ``meta`` says how to re-run it closed-loop
(``manoeuvre``, ``rudder_deg``, ``switch_deg``, ``pitch``, ``speed_kn``, ``heading_deg``,
``wind``: a WindScenario dict, ``dt``), so validation can fly the same manoeuvre again.
"""
from __future__ import annotations

from sim.manoeuvres import turning_circle, zigzag
from sim.triallog import TrialLog
from sim.wind import CALM, WindScenario

STEADY_WIND = WindScenario(speed_mps=10.0, from_deg=45.0)


def _log(traj, wind: WindScenario, extra: dict) -> TrialLog:
    meta = dict(traj.meta, wind=wind.to_dict(), **extra)
    return TrialLog.from_trajectory(traj, meta=meta)


def zigzag_trial(model, m_deg: float, n_deg: float | None = None, wind: WindScenario = CALM,
                 speed_kn: float = 30.0, heading_deg: float = 0.0, log_dt: float = 0.1,
                 duration_s: float | None = None) -> TrialLog:
    n_deg = m_deg if n_deg is None else n_deg
    tr = zigzag(model, m_deg, n_deg, speed_kn=speed_kn, heading_deg=heading_deg, wind=wind,
                log_dt=log_dt, duration_s=duration_s)
    return _log(tr, wind, {"kind": "zigzag", "rudder_deg": m_deg, "switch_deg": n_deg,
                           "heading_deg": heading_deg, "start_s": 2.0})


def turning_trial(model, rudder_deg: float, wind: WindScenario = CALM, speed_kn: float = 30.0,
                  heading_deg: float = 0.0, log_dt: float = 0.1, duration_s: float | None = None) -> TrialLog:
    tr = turning_circle(model, rudder_deg, speed_kn=speed_kn, heading_deg=heading_deg, wind=wind,
                        log_dt=log_dt, duration_s=duration_s)
    return _log(tr, wind, {"kind": "turning", "rudder_deg": rudder_deg, "heading_deg": heading_deg,
                           "start_s": 2.0})


def add_noise(logs, noise, seed: int = 0):
    """Apply a ``sim.noise.NoiseModel`` (or None: unchanged) with seeds seed, seed+1, ..."""
    if noise is None:
        return list(logs)
    from dataclasses import replace
    return [replace(noise, seed=seed + k).apply(lg) for k, lg in enumerate(logs)]


def zigzag_set(model, noise=None, seed: int = 0) -> list:
    logs = [zigzag_trial(model, a) for a in (5.0, 15.0, 25.0)]
    return add_noise(logs, noise, seed)


def fit_set(model, noise=None, seed: int = 0, wind: WindScenario = STEADY_WIND,
            turn_rudder_deg: float = 25.0) -> list:
    logs = [zigzag_trial(model, a) for a in (5.0, 15.0, 25.0)]
    logs.append(turning_trial(model, turn_rudder_deg, wind=wind))
    return add_noise(logs, noise, seed)


def identification_input_trial(model, wind: WindScenario = CALM, duration_s: float = 240.0,
                               schedule_seed: int = 3, rudder_max_deg: float = 25.0,
                               pitch_range: tuple = (0.3, 1.0), speed_kn: float = 30.0) -> TrialLog:
    """Random multi-step rudder with pitch changes (sim.manoeuvres.identification_input), open
    loop (no "kind" in meta: ident.validate does not fly it closed-loop); the defaults are
    ident.advice.candidate_trials' "identification input with pitch changes (240 s)"."""
    from sim.manoeuvres import identification_input, run_schedule
    sch = identification_input(duration_s=duration_s, seed=schedule_seed, rudder_max_deg=rudder_max_deg,
                               pitch_range=pitch_range)
    tr = run_schedule(model, sch, speed_kn=speed_kn, duration_s=duration_s, wind=wind)
    return TrialLog.from_trajectory(tr, meta={"manoeuvre": "identification input", "wind": wind.to_dict(),
                                              "schedule_seed": schedule_seed,
                                              "rudder_max_deg": rudder_max_deg,
                                              "pitch_range": list(pitch_range), "duration_s": duration_s})


CROSSWIND = WindScenario(speed_mps=10.0, from_deg=90.0)


def informative_set(model, noise=None, seed: int = 0, crosswind_zigzag: bool = True) -> list:
    """``fit_set`` plus the extra trials ident.advice recommends for it: the calm 240 s
    identification input with pitch changes (mainly C_R1) and, with ``crosswind_zigzag``, a
    15/15 zig-zag in a 10 m/s crosswind from 90 deg (mainly Y_Av, X_Auv).
    Noise seeds: seed..seed+3 for the fit_set trials (identical to ``fit_set(model, noise, seed)``),
    seed+4, seed+5 for the extra ones."""
    logs = fit_set(model)
    logs.append(identification_input_trial(model))
    if crosswind_zigzag:
        logs.append(zigzag_trial(model, 15.0, wind=CROSSWIND))
    return add_noise(logs, noise, seed)


def held_out_set(model, noise=None, seed: int = 1000) -> list:
    logs = [zigzag_trial(model, 10.0), zigzag_trial(model, 20.0), turning_trial(model, 20.0)]
    return add_noise(logs, noise, seed)


# The reference synthetic craft of the consistency studies and the tests: fixed numbers, so the
# structural facts they check do not move when sim's default model is regenerated (these are the
# seed-structure envelope fit to lcac-physics-v1 of commit 9ab89b9, 6 significant digits).
REFERENCE_COEFFICIENTS = {
    "X_Au": -598.305, "X_Auu": -24.0393, "X_Avv": -20.4888, "X_Auv": 11.4015, "X_Hu": -10756.7,
    "X_Huu": 404.976, "X_Hvv": 228.141, "X_Huv": -100.539, "Y_Av": -720.71, "Y_Avv": -71.6945,
    "Y_Auv": -79.5234, "Y_Hv": -18714.3, "Y_Hvv": -262.839, "Y_Huv": 456.345, "N_Av": 9974.89,
    "N_Ar": -1884660.0, "N_Avvv": 10.6617, "N_Arrr": 1429000.0, "N_Avvr": -314.506, "N_Avrr": 11096.4,
    "N_Hv": -9810.91, "N_Hr": -1884660.0, "N_Hbeta": 89255.1, "N_Hvvv": -53.6623, "N_Hrrr": 1429000.0,
    "N_Hvvr": 5.8086, "N_Hvrr": 13503.9, "C_R1": 0.178428, "C_R2": -0.0580429, "C_R3": 1.63264,
    "C_R4": 3.03524,
}


def reference_model(name: str = "reference-mmg"):
    from sim.mmg import MMGConstants, MMGModel
    return MMGModel(REFERENCE_COEFFICIENTS, MMGConstants(), name=name)
