"""Regenerate sim's default MMG model from physics-model trials through the identification pipeline.

    python -m ident.make_default [--out sim/data/default_mmg.json] [--docs docs/identification]
                                 [--method ls] [--structure mmg-3dof-hump-v1]

1. Trials of the physics model (sim.physics, the stand-in for the real craft): the standard fit set
   (5/5, 15/15, 25/25 zig-zags and a 25 deg turning circle in a steady 10 m/s wind; 10 Hz logs)
   and envelope trials (acceleration from rest, coasting, astern, a random identification input
   with pitch and bow-thruster changes from 10 kn), so the model holds away from 30 kn.
2. ``ident.identify`` from an initial guess (the seed structure's envelope fit to the physics
   forces, sim.fit_default; the variant's extra terms at 0 with priors EXTRA_PRIOR).
3. Identifiability (inside identify), experiment advice (ident.advice), validation on held-out
   10/10 and 20/20 zig-zags and a 20 deg turning circle against the physics model (ident.validate).
4. The model file (with provenance) and the report: docs/identification/report.md, report.json,
   figures/.

Structure: ``mmg-3dof-hump-v1`` by default, since the seed's ``mmg-3dof-v1`` cannot represent the
wave-making hump and the speed dependence of the hull's air yaw moment (bench/study_realism.py).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import time
from pathlib import Path

from sim.mmg import MMGModel
from sim.modelfile import DEFAULT_MODEL_PATH, save_model
from sim.physics import PhysicsModel

VARIANT = "mmg-3dof-hump-v1"
EXTRA_PRIOR = {"X_Hw1": 3e4, "X_Hw1d": 3e4, "Y_Hw1": 3e4, "Y_Hw1d": 3e4, "X_Hw2": 3e4, "Y_Hw2": 3e4,
               "N_Auv": 2e3, "N_Hvv": 2e3}   # N, N, ..., N s^2/m: the size of the physics' hump drag


def start_model(ph, structure: str = VARIANT) -> MMGModel:
    """Initial guess: the seed structure's envelope fit to the physics forces (sim.fit_default),
    a variant's extra terms at 0."""
    from sim.fit_default import fit
    base, _ = fit(ph)
    return MMGModel(base.coefficients, base.constants, name=f"start-{structure}", structure=structure)


def envelope_trials(ph) -> list:
    """Trials beyond the fit set so the default model also holds away from 30 kn: acceleration
    from rest (through the hump), coasting down, going astern, and a random identification input
    with pitch, differential pitch and bow-thruster changes from 10 kn (10 Hz logs)."""
    from sim.manoeuvres import identification_input, run_schedule, straight_run
    from sim.triallog import TrialLog
    out = []
    for name, tr in (("straight run 0 kn pitch 1", straight_run(ph, 0.0, 1.0, 300.0)),
                     ("straight run 30 kn pitch 0", straight_run(ph, 30.0, 0.0, 120.0)),
                     ("straight run 0 kn pitch -0.5", straight_run(ph, 0.0, -0.5, 120.0)),
                     ("identification input from 10 kn",
                      run_schedule(ph, identification_input(240.0, seed=7, pitch_range=(0.2, 1.0)), speed_kn=10.0,
                                   duration_s=240.0))):
        out.append(TrialLog.from_trajectory(tr, meta={"manoeuvre": name}))
    return out


def prior_options(model) -> dict:
    return {n: v for n, v in EXTRA_PRIOR.items() if n in model.coefficient_names}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(DEFAULT_MODEL_PATH))
    ap.add_argument("--docs", default="docs/identification")
    ap.add_argument("--method", default="ls", choices=("ekf", "ls", "oe"))
    ap.add_argument("--structure", default=VARIANT)
    ap.add_argument("--compare", default="ekf,oe", help="other methods shown side by side in the report")
    a = ap.parse_args(argv)
    import ident
    from ident.advice import advise
    from ident.report import write_report
    from ident.trials import fit_set, held_out_set
    from ident.validate import validate

    t0 = time.perf_counter()
    ph = PhysicsModel()
    fit, held = fit_set(ph) + envelope_trials(ph), held_out_set(ph)
    base = start_model(ph, a.structure)
    print(f"trials flown ({time.perf_counter() - t0:.1f} s); identifying {a.structure} with {a.method}", flush=True)

    def progress(f, msg):
        print(f"\r  {100 * f:5.1f}% {msg[:60]:60s}", end="", flush=True)

    res = ident.identify(fit, method=a.method, base_model=base, options={"prior_std": prior_options(base)},
                         progress=progress)
    print(f"\nidentified in {res.elapsed_s:.1f} s", flush=True)
    others = []
    for m in a.compare.split(",") if a.compare else []:
        if m == a.method:
            continue
        try:
            others.append(ident.identify(fit, method=m, base_model=base, progress=progress,
                                         options={"prior_std": prior_options(base), "identifiability": False}))
            print(f"\n{m}: {others[-1].elapsed_s:.1f} s", flush=True)
        except Exception as e:  # noqa: BLE001 - the comparison is optional; say why it is missing
            print(f"\n{m} failed: {type(e).__name__}: {e}", flush=True)
    print("advice and validation ...", flush=True)
    ps = {n: float(res.prior_std[list(res.names).index(n)]) for n in res.free}
    adv = advise(res.model, fit, list(res.free), ps)
    val = validate(res.model, held, truth=ph)
    docs = Path(a.docs)
    summary = []
    for tr in val["trials"]:
        for k, c in ((tr.get("metrics") or {}).get("compare") or {}).items():
            if k in ("first_overshoot_deg", "second_overshoot_deg", "tactical_diameter_m"):
                summary.append(f"{tr['name']} {k}: {c['identified']:.3g} (physics {c['reference']:.3g})")
    notes = [f"Regenerated by `python -m ident.make_default` on {_dt.date.today().isoformat()}: physics-model "
             f"trials (sim.physics, default parameters), structure `{a.structure}`, method `{a.method}`, "
             "initial guess the envelope fit of sim.fit_default; the truth is the physics model, not an MMG "
             "model, so there is no coefficient truth column.",
             "Held-out validation against the physics model: " + "; ".join(summary),
             "The standard deviations are statistical (the measurement-noise model) and say nothing of the "
             "structural error: the physics model is not an MMG model, so methods that all reproduce the "
             "held-out manoeuvres can still disagree on single coefficients (see the side-by-side table)."]
    write_report(res, docs / "report.md", docs / "report.json", figures_dir=docs / "figures", validation=val,
                 advice=adv, title="Identification of the default MMG model from physics-model trials", notes=notes,
                 compare=others)
    prov = {"method": f"ident.identify(method={a.method!r}) on physics-model trials",
            "command": "python -m ident.make_default", "truth": "lcac-physics-v1 (default parameters)",
            "trials": [str(lg.meta.get("manoeuvre")) for lg in fit], "structure": a.structure,
            "report": str(docs / "report.md"), "validation": summary, "date": _dt.date.today().isoformat(),
            "warnings": list(res.warnings)}
    model = res.model.with_coefficients(res.theta, name="default-mmg")
    save_model(model, a.out, prov)
    json.loads(Path(a.out).read_text())
    bad = [n for n, v in model.coefficients.items() if not math.isfinite(v)]
    if bad:
        raise SystemExit(f"non-finite coefficients {bad}: model not usable")
    print(f"wrote {a.out} and {docs / 'report.md'} in {time.perf_counter() - t0:.0f} s")
    for s in summary:
        print("  " + s)


if __name__ == "__main__":
    main()
