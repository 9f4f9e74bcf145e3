"""A quick look at the EKF's efficiency and calibration (issue 14) on a few seeds, for tuning.

    python -m bench.ekf_efficiency [--seeds 5] [--sets fit,pitch+crosswind] [--method ekf]
                                   [--options '{"passes": 5}'] [--table]

The same trials, noise seeds, initial guess and bounds as bench.study_consistency's noisy blocks
(its functions, not a copy): per trial set, the worst rms error / prior-free Cramer-Rao bound and the
rms(error) / mean(reported std) ratios outside 0.75-1.33, over ``--seeds`` seeds (0 .. seeds-1, the
study's first seeds).  Few seeds give a rough figure (the rms of 5 seeds has a relative spread of
about 30 %): a screen for what to try in the full study, not a replacement for it.  The bound of each
trial set is cached in /tmp (it depends only on the truth, the guess and the trials).
"""
from __future__ import annotations

if __name__ == "__main__":
    from ident.cluster import one_blas_thread
    one_blas_thread()

import argparse
import hashlib
import json
import pickle
import time
from pathlib import Path

import numpy as np

import ident
from bench.study_consistency import EXTENDED, design_bound, initial_guess, judge, statistical_bars
from ident.trials import fit_set, reference_model
from sim.noise import NoiseModel

SETS = {"fit": lambda m, noise, seed: fit_set(m, noise=noise, seed=seed), **{k: v[1] for k, v in EXTENDED.items()}}


def cached_bound(name, truth, guess, make):
    key = hashlib.sha1(json.dumps([name, truth.theta.tolist(), guess.theta.tolist()]).encode()).hexdigest()[:12]
    path = Path(f"/tmp/ekf_efficiency_bound_{key}.pkl")
    if path.exists():
        return pickle.loads(path.read_bytes())
    out = design_bound(truth, guess, make)
    path.write_bytes(pickle.dumps(out))
    return out


def reference_theta(name, truth, guess, make, s):
    """Output error's estimate (default options) on seed s of the set: an (almost) efficient estimate
    of the same data, cached in /tmp; the EKF's distance to it is the EKF's excess error, far less
    noisy over a few seeds than its error."""
    key = hashlib.sha1(json.dumps([name, s, truth.theta.tolist(), guess.theta.tolist()]).encode()).hexdigest()[:12]
    path = Path(f"/tmp/ekf_efficiency_oe_{key}.pkl")
    if path.exists():
        return pickle.loads(path.read_bytes())
    res = ident.identify(make(truth, NoiseModel(), 100 * s), method="oe", base_model=guess,
                         options={"identifiability": False})
    th = dict(zip(res.names, res.theta.tolist()))
    path.write_bytes(pickle.dumps(th))
    return th


def run_set(name, seeds, method, options, table=False, reference=False):
    truth = reference_model()
    guess = initial_guess(truth)
    make = SETS[name]
    a, design = cached_bound(name, truth, guess, make)
    per_coef, per_combo, design_pass = {}, {}, []
    t0 = time.perf_counter()
    for s in range(seeds):
        res = ident.identify(make(truth, NoiseModel(), 100 * s), method=method, options=options, base_model=guess)
        rows, combos = judge(res, truth)
        if reference:
            ref = reference_theta(name, truth, guess, make, s)
            for r in rows:
                k = list(res.names).index(r["name"])
                r["d_ref"] = (res.theta[k] - ref[r["name"]]) / abs(truth.theta[k])
        by = {r["name"]: r for r in rows}
        design_pass.append(all(abs(by[n]["rel"]) <= design["bars"][n] for n in design["identified"]))
        for r in rows:
            if r["status"] != "identified":
                continue
            pc = per_coef.setdefault(r["name"], {"linear": r["linear"], "rel": [], "std": [], "d_ref": []})
            pc["rel"].append(float(r["rel"]))
            pc["d_ref"].append(float(r.get("d_ref", np.nan)))
            pc["std"].append(float(r["rel_std"]))
        for c in combos:
            if c["informed"]:
                pk = per_combo.setdefault(c["key"], {"expr": c["expr"], "rel": [], "std": []})
                pk["rel"].append(float(c["rel"]))
                pk["std"].append(float(c["rel_std"]))
    dt = time.perf_counter() - t0
    md, summary = statistical_bars(truth, a, design, method, per_coef, per_combo, design_pass, seeds)
    if table:
        print("\n".join(md[md.index("") + 1:]))
    ratios = {}
    for line in md:
        if line.startswith("| ") and not line.startswith("| identified") and "combination" not in line:
            cells = [c.strip() for c in line.strip("|").split("|")]
            ratios[cells[0]] = (float(cells[5].split()[0]), float(cells[8].split()[0]))
    names = list(a["names"])
    from ident import accuracy
    pf = accuracy.prior_free_cov(a)
    bound = {n: np.sqrt(max(pf[i, i], 0.0)) / abs(truth.coefficients[n]) for i, n in enumerate(names)}
    std_b = {n: np.mean(pc["std"]) / bound[n] for n, pc in per_coef.items()}
    print(f"{name}: mean reported std / prior-free bound: " + ", ".join(f"{n} {v:.2f}" for n, v in std_b.items()))
    print(f"{name}: median {np.median(list(std_b.values())):.2f}, max {max(std_b.values()):.2f}")
    if reference:
        dr = {n: np.sqrt(np.nanmean(np.square(pc["d_ref"]))) / bound[n] for n, pc in per_coef.items()}
        print(f"{name}: rms (estimate - output error's) / bound: " + ", ".join(f"{n} {v:.2f}" for n, v in dr.items()))
        print(f"{name}: median {np.median(list(dr.values())):.2f}, max {max(dr.values()):.2f} "
              f"({max(dr, key=dr.get)}); mean of squares {np.mean(np.square(list(dr.values()))):.3f}")
    cal = [r[0] for r in ratios.values()]
    eff = [r[1] for r in ratios.values()]
    print(f"{name}: {seeds} seeds, {dt / max(seeds, 1):.1f} s each; efficiency worst {max(eff):.2f} "
          f"(median {np.median(eff):.2f}); rms/std min {min(cal):.2f} median {np.median(cal):.2f} max {max(cal):.2f}")
    print(f"   {summary}", flush=True)
    return ratios


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--sets", default="fit,pitch+crosswind", help=f"comma list of {sorted(SETS)}")
    ap.add_argument("--method", default="ekf")
    ap.add_argument("--options", default="{}", help="identify's options, JSON")
    ap.add_argument("--table", action="store_true", help="print the per-coefficient table")
    ap.add_argument("--reference", action="store_true",
                    help="also the rms distance to output error's estimate on the same seed, over the bound")
    a = ap.parse_args(argv)
    options = json.loads(a.options)
    print(f"method {a.method}, options {options}", flush=True)
    for name in [s for s in a.sets.split(",") if s]:
        if name not in SETS:
            ap.error(f"unknown set {name!r}; known: {sorted(SETS)}")
        run_set(name, a.seeds, a.method, options or None, a.table, a.reference)


if __name__ == "__main__":
    main()
