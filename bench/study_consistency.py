"""Consistency study, the seed's experiment done honestly (issue 3, "Done when").

Trials generated with the MMG model and known coefficients (ident.trials.reference_model):
5/5, 15/15 and 25/25 zig-zags plus a 25 deg turning circle in a steady 10 m/s wind, logged at
10 Hz.  The initial guess is the truth with every coefficient off by +-20% (the seed's Table 1:
many coefficients ended at exactly +-20%, never moved).

1. noise-free: every identified coefficient and every informed combination within 1% of the
   truth? every confounded one flagged?
2. the default measurement noise (sim.noise.NoiseModel()): identified linear coefficients
   within 3%, nonlinear within 15%; 95% intervals of the default method covering the truth,
   over 20 noise seeds.

    python -m bench.study_consistency [--seeds 20] [--methods ekf,oe] [--quick]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import ident
from ident.report import write_report
from ident.trials import fit_set, reference_model
from sim.noise import NoiseModel

Z95 = 1.959963984540054


def is_linear(model, name) -> bool:
    """Degree at most one in the motion variables and the rudder angle (u, v, r, ua, va, beta,
    delta), no |.| factor: X_Au, X_Hu, Y_Av, Y_Hv, N_Av, N_Ar, N_Hv, N_Hr, N_Hbeta, C_R1, C_R4."""
    t = {t.name: t for t in model.terms}[name]
    deg = sum(p for f, p in t.factors if f in ("u", "v", "r", "ua", "va", "beta", "delta"))
    return deg <= 1 and not any(f in ("av", "ava", "adelta") for f, _ in t.factors)


def initial_guess(truth, seed=1):
    rng = np.random.default_rng(seed)
    return truth.with_coefficients(truth.theta * (1 + 0.2 * rng.choice([-1.0, 1.0], truth.theta.size)), name="guess")


def judge(res, truth):
    """Per coefficient (identified ones) and per informed combination: relative error."""
    A = res.identifiability
    names = list(res.names)
    rows = []
    for n in res.free:
        k = names.index(n)
        st = A["status"][n]
        rel = (res.theta[k] - truth.theta[k]) / truth.theta[k]
        cover = abs(res.theta[k] - truth.theta[k]) <= Z95 * res.std[k]
        rows.append({"name": n, "status": st, "rel": rel, "cover": cover, "linear": is_linear(truth, n)})
    combos = []
    for g in A["groups"]:
        for c in g["combinations"]:
            tv = sum(w * truth.coefficients[n] for n, w in c["weights"].items())
            combos.append({"expr": c["expression"], "informed": c["informed"], "rel": (c["estimate"] - tv) / tv,
                           "cover": abs(c["estimate"] - tv) <= Z95 * c["std"]})
    return rows, combos


def structural_facts(truth, logs) -> list:
    """The issue's quick check, redone: posterior/prior std (prior 20% of each coefficient, default
    noise) from the three calm zig-zags, and with the turning circle in wind added."""
    from ident.identifiability import analyse
    from ident.trials import zigzag_set
    calm = analyse(truth, zigzag_set(truth))
    wind = analyse(truth, logs)
    lines = ["### Structural facts (ident.identifiability, prior 20% of each coefficient, default noise)", "",
             "| coefficient | post./prior std, 3 calm zig-zags | status | + turning circle in wind | status |"
             " posterior std / value (with wind) |", "|---|---:|---|---:|---|---:|"]
    for k, n in enumerate(calm.names):
        lines.append(f"| {n} | {calm.ratio[k]:.3f} | {calm.status[n]} | {wind.ratio[k]:.3f} | {wind.status[n]} | "
                     f"{100 * wind.posterior_std[k] / abs(wind.theta[k]):.2f}% |")
    for lab, a in (("calm zig-zags", calm), ("+ turning circle in wind", wind)):
        lines += ["", f"Confounded groups, {lab}: " + "; ".join(
            f"{' + '.join(g['members'])} ({g['note']}; combination {'informed' if g['informed'] else 'NOT informed'})"
            for g in a.groups)]
    print("\n".join(lines), flush=True)
    return lines + [""]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--methods", default="ekf,oe", help="methods for the noise-free part")
    ap.add_argument("--noisy-method", default="ekf", help="the default method (coverage over seeds)")
    ap.add_argument("--report", default=None, help="write the noise-free report of the first method here")
    a = ap.parse_args(argv)
    truth = reference_model()
    guess = initial_guess(truth)
    out = ["Truth: `ident.trials.reference_model()` (seed structure, fixed coefficients); trials: 5/5, 15/15, "
           "25/25 zig-zags and a 25 deg turning circle in a steady 10 m/s wind from 45 deg, 10 Hz; initial "
           "guess: every coefficient off by +-20%; statuses from ident.identifiability on the result.", ""]
    logs = fit_set(truth)
    out += structural_facts(truth, logs)
    # 1. noise-free
    out += ["### Noise-free", "", "| method | time [s] | identified | within 1% | combinations informed | "
            "within 1% | confounded flagged | worst identified |", "|---|---:|---:|---:|---:|---:|---|---|"]
    for method in a.methods.split(","):
        t0 = time.perf_counter()
        res = ident.identify(logs, method=method, base_model=guess)
        dt = time.perf_counter() - t0
        rows, combos = judge(res, truth)
        idn = [r for r in rows if r["status"] == "identified"]
        ok = [r for r in idn if abs(r["rel"]) <= 0.01]
        ci = [c for c in combos if c["informed"]]
        cok = [c for c in ci if abs(c["rel"]) <= 0.01]
        flagged = sorted({n for g in res.identifiability["groups"] for n in g["members"]})
        worst = max(idn, key=lambda r: abs(r["rel"])) if idn else None
        print(f"noise-free {method}: {dt:.1f} s; identified {len(ok)}/{len(idn)} within 1%; "
              f"combinations {len(cok)}/{len(ci)} within 1%; flagged {flagged}")
        for r in rows:
            print(f"   {r['name']:8s} {r['status']:15s} {100 * r['rel']:+8.3f}%")
        for c in combos:
            print(f"   {c['expr']:20s} informed={c['informed']} {100 * c['rel']:+8.3f}%")
        out.append(f"| {method} | {dt:.1f} | {len(idn)} | {len(ok)} | {len(ci)} | {len(cok)} | "
                   f"{', '.join(flagged)} | {worst['name'] if worst else '—'} {100 * worst['rel']:+.2f}% |"
                   if worst else f"| {method} | {dt:.1f} | 0 | 0 | {len(ci)} | {len(cok)} | {', '.join(flagged)} | — |")
        if a.report and method == a.methods.split(",")[0]:
            write_report(res, a.report, truth=truth, title=f"Consistency (noise-free, {method})")
    out.append("")
    # 2. noise, seeds
    m = a.noisy_method
    lin_ok = lin_n = nl_ok = nl_n = cov_ok = cov_n = 0
    t0 = time.perf_counter()
    per_seed = []
    misses = {}
    for s in range(a.seeds):
        noisy = fit_set(truth, noise=NoiseModel(), seed=100 * s)
        res = ident.identify(noisy, method=m, base_model=guess)
        rows, combos = judge(res, truth)
        c1 = c2 = 0
        for r in rows:
            if r["status"] == "identified":
                good = abs(r["rel"]) <= (0.03 if r["linear"] else 0.15)
                if r["linear"]:
                    lin_n += 1
                    lin_ok += good
                else:
                    nl_n += 1
                    nl_ok += good
                if not good:
                    misses.setdefault(r["name"], []).append(f"{100 * float(r['rel']):+.1f}")
                cov_n += 1
                cov_ok += bool(r["cover"])
                c1 += 1
                c2 += bool(r["cover"])
        for c in combos:
            if c["informed"]:
                cov_n += 1
                cov_ok += bool(c["cover"])
        per_seed.append(c2 / max(c1, 1))
        print(f"seed {s}: coverage of identified {c2}/{c1}", flush=True)
    dt = time.perf_counter() - t0
    cover = cov_ok / max(cov_n, 1)
    print(f"noisy ({m}, {a.seeds} seeds, {dt:.0f} s): linear within 3%: {lin_ok}/{lin_n}; nonlinear within 15%: "
          f"{nl_ok}/{nl_n}; 95% interval coverage {cover:.3f} ({cov_ok}/{cov_n})")
    out += [f"### Default measurement noise, {a.seeds} seeds, method {m}", "",
            f"- identified linear coefficients within 3%: {lin_ok}/{lin_n} (over all seeds)",
            f"- identified nonlinear coefficients within 15%: {nl_ok}/{nl_n}",
            f"- 95% intervals covering the truth (identified coefficients and informed combinations): "
            f"**{100 * cover:.1f}%** ({cov_ok}/{cov_n}); per seed min {100 * min(per_seed):.0f}%, "
            f"max {100 * max(per_seed):.0f}%", f"- time for {a.seeds} identifications: {dt:.0f} s",
            "- outside their bound (coefficient: errors in % over the seeds where it was identified): "
            + ("; ".join(f"{n}: {', '.join(v)}" for n, v in sorted(misses.items())) or "none"), ""]
    body = "\n".join(out)
    print(body)
    try:
        from bench._record import record
        record("ident consistency study", body, "python -m bench.study_consistency " + " ".join(argv or sys.argv[1:]))
    except Exception as e:  # noqa: BLE001
        print("could not record:", e)


if __name__ == "__main__":
    main()
