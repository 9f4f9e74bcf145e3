"""Experiment advice: which extra trial would separate what the given trials leave confounded.

Each candidate trial is flown with the model (the current estimate), its output sensitivity
computed like the given trials' (ident.identifiability), and judged by what adding it changes:
the information it adds along the given data's unresolved directions (singular value in prior
units: the direction is then known to 1/sqrt(1 + s^2) of its prior) and the statuses after
re-analysis of the trials plus the candidate.  The best candidate is demonstrated: the status
of every coefficient before and after adding it.

Design (ident.accuracy.design): the chance that an efficient estimator meets 3 % (linear
coefficients) / 15 % (nonlinear) on every coefficient the given trials identify, from the
analysis' covariance (with the prior, and prior-free), in ``design`` and the summary; each
candidate's ``design_probability`` is the same chance with it added (with the prior).

The candidates are judged one task each (``candidate_task``), serially or on a Dask cluster
(``cluster``: an ident.cluster.Cluster), with the same result either way.

    python -m ident.advice MODEL.json TRIAL.csv ... [--json out.json] [--scheduler ADDRESS | --workers N]
"""
from __future__ import annotations

if __name__ == "__main__":    # one BLAS thread, as on Dask's workers: the same digits serially and on a cluster
    from ident.cluster import one_blas_thread
    one_blas_thread()

import math

import numpy as np

from sim.manoeuvres import identification_input, run_schedule
from sim.triallog import CHANNEL_GROUPS, TrialLog, with_channel_rates
from sim.wind import WindScenario

from .accuracy import design as design_of, design_text
from .identifiability import _prior_array, analyse, sensitivity_blocks
from .trials import turning_trial, zigzag_trial

RANK = {"not identified": 0, "combination": 1, "identified": 2}
GROUPS = tuple(dict.fromkeys(CHANNEL_GROUPS.values()))     # (x, y), (psi,), (u, v), (r,): one sensor each
GROUP_LABEL = {"x": "positions (x, y)", "psi": "heading", "u": "velocities (u, v)", "r": "yaw rate"}


def sensors_of(trials) -> dict:
    """The sensors of the given trials, for logging the candidates the same way: {"absent": the
    channel groups no given trial logs ("x" for x, y; "u" for u, v; "r"), "hz": {group: rate}}
    for the groups logged at a lower rate than the rows (the lowest rate among the trials)."""
    absent, hz = [], {}
    for g in GROUPS:
        logged = [lg for lg in trials if getattr(lg, g[0], None) is not None]
        if not logged and g[0] != "psi":
            absent.append(g[0])
            continue
        for lg in logged:
            a = np.asarray(getattr(lg, g[0]), dtype=float)
            ok = np.isfinite(a)
            if not ok.all() and ok.sum() > 1:
                t = np.asarray(lg.t, dtype=float)[ok]
                rate = (ok.sum() - 1) / float(t[-1] - t[0])
                hz[g[0]] = float(min(hz.get(g[0], math.inf), rate))
    return {"absent": absent, "hz": hz}


def with_sensors(log: TrialLog, sensors: dict) -> TrialLog:
    """``log`` (a candidate, every channel at its rows' rate) as the given trials' sensors would
    have logged it: the absent channels dropped, the slower ones thinned to their rate."""
    drop = {}
    for g in sensors.get("absent", []):
        for c in next(gr for gr in GROUPS if gr[0] == g):
            drop[c] = None
    out = log.copy(**drop) if drop else log
    hz = {g: r for g, r in (sensors.get("hz") or {}).items() if g not in drop}
    return with_channel_rates(out, hz) if hz else out


def candidate_trials(model, wind_speed_mps: float = 10.0) -> list:
    """(name, TrialLog) of the candidate extra trials, flown with the model (by the compiled
    loop of ident.compiled where numba is installed: the simulator's steps, 1e-13 apart)."""
    from .compiled import Flight, functions
    if functions(model) is not None:
        model = Flight(model)
    out = []
    for d in (0.0, 90.0, 180.0):
        w = WindScenario(speed_mps=wind_speed_mps, from_deg=d)
        out.append((f"turning circle 25 deg in a steady {wind_speed_mps:g} m/s wind from {d:g} deg",
                    turning_trial(model, 25.0, wind=w)))
    out.append(("turning circle 25 deg, calm", turning_trial(model, 25.0)))
    w = WindScenario(speed_mps=wind_speed_mps, from_deg=90.0)
    out.append((f"zig-zag 15/15 in a {wind_speed_mps:g} m/s crosswind (from 90 deg)", zigzag_trial(model, 15.0, wind=w)))
    for wname, w in (("calm", WindScenario()), (f"{wind_speed_mps:g} m/s wind from 45 deg",
                                                WindScenario(speed_mps=wind_speed_mps, from_deg=45.0))):
        sch = identification_input(duration_s=240.0, seed=3, rudder_max_deg=25.0, pitch_range=(0.3, 1.0))
        tr = run_schedule(model, sch, duration_s=240.0, wind=w)
        out.append((f"identification input with pitch changes (240 s), {wname}",
                    TrialLog.from_trajectory(tr, meta={"manoeuvre": "identification input", "wind": w.to_dict()})))
    return out


def candidate_task(args):
    """One candidate judged: (model, trials, free, p, noise_std, stride, max_step_s, blocks, dirs,
    log) -> (gains along the unresolved directions, the analysis of the trials plus the candidate)."""
    model, trials, free, p, noise_std, stride, max_step_s, blocks, dirs, log = args
    cb = sensitivity_blocks(model, [log], free, p, noise_std, stride, max_step_s)[0]
    gains = [float(np.linalg.norm(cb @ v)) for _, v in dirs]
    after = analyse(model, list(trials) + [log], free, p, noise_std=noise_std, blocks=list(blocks) + [cb])
    return gains, after


def advise(model, trials, free=None, prior_std=None, noise_std=None, candidates=None, stride: int = 2,
           max_step_s: float = 0.2, blocks=None, cluster=None) -> dict:
    """Evaluate ``candidates`` ((name, TrialLog) list; default ``candidate_trials(model)``) as extra
    trials, on ``cluster`` (ident.cluster.Cluster; default serially); returns {"summary",
    "candidates": [...], "demonstration": {...}} (JSON-able)."""
    names = list(model.coefficient_names)
    free = names if free is None else list(free)
    p = _prior_array(model, free, prior_std)
    if blocks is None:
        blocks = sensitivity_blocks(model, trials, free, p, noise_std, stride, max_step_s)
    base = analyse(model, trials, free, p, noise_std=noise_std, blocks=blocks)
    todo = [n for n in free if base.status[n] != "identified"]
    # the base's unresolved directions (theta coordinates -> prior units)
    dirs = []
    for g in base.groups:
        for d in g["unresolved_directions"]:
            v = np.zeros(len(free))
            for n, w in d.items():
                v[free.index(n)] = w
            dirs.append((g["members"], v / p))
    for n in free:
        if base.status[n] == "not identified" and base.group_of(n) is None:
            v = np.zeros(len(free))
            v[free.index(n)] = 1.0
            dirs.append(([n], v))
    dirs = [(m, v / np.linalg.norm(v)) for m, v in dirs]
    sensors = sensors_of(trials)
    same = bool(sensors["absent"] or sensors["hz"])
    if candidates is None:              # log the candidates with the sensors of the given trials
        cands = [(n, with_sensors(lg, sensors)) for n, lg in candidate_trials(model)]
    else:
        cands = candidates
    rows, analyses = [], []
    if cluster is None:
        from .cluster import Cluster
        cluster = Cluster()
    judged = cluster.map(candidate_task, [(model, trials, free, p, noise_std, stride, max_step_s, blocks, dirs, log)
                                          for _, log in cands], label="candidate trials", progress=cluster.distributed)
    for (name, log), (gains, after) in zip(cands, judged):
        improved = sum(RANK[after.status[n]] > RANK[base.status[n]] for n in free)
        worse = sum(RANK[after.status[n]] < RANK[base.status[n]] for n in free)
        s_res = math.sqrt(1.0 / base.r_max ** 2 - 1.0)
        rows.append({"name": name, "unresolved": len(dirs), "resolved": int(sum(g >= s_res for g in gains)),
                     "min_gain": min(gains) if gains else 0.0, "changed": improved - worse,
                     "improved": improved, "duration_s": float(log.t[-1] - log.t[0]),
                     "design_probability": design_of(after.to_dict(), model, prior_free=False)["probability"],
                     "gains": [{"members": m, "gain": g} for (m, _), g in zip(dirs, gains)]})
        analyses.append(after)
    order = sorted(range(len(rows)), key=lambda k: (-rows[k]["changed"], -rows[k]["resolved"], rows[k]["duration_s"]))
    rows = [rows[k] for k in order]
    analyses = [analyses[k] for k in order]
    demo = None
    if rows:
        a = analyses[0]
        demo = {"trial": rows[0]["name"],
                "rows": [{"name": n, "before": base.status[n], "after": a.status[n],
                          "ratio_before": float(base.ratio[k]), "ratio_after": float(a.ratio[k]),
                          "show": n in todo} for k, n in enumerate(free)],
                "groups_before": [g["members"] for g in base.groups],
                "groups_after": [g["members"] for g in a.groups],
                "counts_before": _counts(base), "counts_after": _counts(a)}
    design = design_of(base.to_dict(), model)
    left = [(g["members"], g["note"]) for g in (analyses[0].groups if rows else base.groups)]
    summary = (f"The given trials leave {len(todo)} of {len(free)} coefficients not identified on their own "
               f"({len(base.groups)} confounded groups). "
               + (f"The most informative extra trial is: {rows[0]['name']} "
                  f"({rows[0]['improved']} status{'' if rows[0]['improved'] == 1 else 'es'} improved)." if rows
                  else "No candidate given.")
               + (" Still confounded after it: " + "; ".join(f"{', '.join(m)} ({note})" for m, note in left) + "."
                  if left else "")
               + (" The candidates are judged as logged with the sensors of the given trials ("
                  + "; ".join([f"no {GROUP_LABEL[g]}" for g in sensors["absent"]]
                              + [f"{GROUP_LABEL[g]} at {r:.3g} Hz" for g, r in sensors["hz"].items()])
                  + ")." if same and candidates is None else "")
               + " " + design_text(design)
               + (f" With {rows[0]['name']} added: {100 * rows[0]['design_probability']:.1f} %." if rows else ""))
    return {"summary": summary, "candidates": rows, "demonstration": demo, "sensors": sensors, "design": design}


def advise_result(result, trials, candidates=None, cluster=None) -> dict:
    """``advise`` about an identification result: its model (the estimate), its free coefficients,
    prior standard deviations and measurement noise (the defaults with the result's meas_std)."""
    from .options import DEFAULT_MEAS_STD
    names = list(result.names)
    free = list(result.free)
    prior = {n: float(result.prior_std[names.index(n)]) for n in free}
    noise = {**DEFAULT_MEAS_STD, **((getattr(result, "options", None) or {}).get("meas_std") or {})}
    found = (getattr(result, "extra", None) or {}).get("outliers")
    if found:                           # the samples the identification left out, left out here too
        from .outliers import without
        trials = without(list(trials), found)
    return advise(result.model, trials, free, prior, noise_std=noise, candidates=candidates, cluster=cluster)


def _counts(a) -> dict:
    return {s: sum(v == s for v in a.status.values()) for s in RANK}


def main(argv=None) -> int:
    """``python -m ident.advice MODEL TRIAL...``: which extra trial would inform most of what the
    trials leave undetermined about the model's coefficients (the nonzero ones free, prior std
    20 % of each, ident.identifiability's default)."""
    import argparse
    import json
    from pathlib import Path

    from sim.modelfile import load_model
    from sim.triallog import read_trial_log

    from .cluster import add_cluster_args, cluster_from_args
    ap = argparse.ArgumentParser(prog="python -m ident.advice", description=main.__doc__.split("\n\n")[0])
    ap.add_argument("model", help="model file (sim.modelfile): the current estimate")
    ap.add_argument("trials", nargs="+", help="the trial logs run so far (CSV)")
    ap.add_argument("--json", help="write the whole advice (every candidate) here")
    add_cluster_args(ap)
    a = ap.parse_args(argv)
    model = load_model(a.model)
    trials = [read_trial_log(Path(p), name=str(p)) for p in a.trials]
    free = [n for n, v in model.coefficients.items() if v != 0.0]      # as identify: a 0 has no prior
    held = [n for n in model.coefficient_names if n not in free]
    if held:
        print(f"held at 0 (no prior from a zero value): {held}")
    with cluster_from_args(a) as c:
        out = advise(model, trials, free=free, cluster=c)
    print(out["summary"])
    for k, r in enumerate(out["candidates"], 1):
        print(f"{k}. {r['name']}: {r['improved']} statuses improved, {r['resolved']}/{r['unresolved']} "
              f"unresolved directions resolved, {r['duration_s']:.0f} s")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
