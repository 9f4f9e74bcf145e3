"""Consistency study, the seed's experiment done honestly (issue 3, "Done when").

Trials generated with the MMG model and known coefficients (ident.trials.reference_model):
5/5, 15/15 and 25/25 zig-zags plus a 25 deg turning circle in a steady 10 m/s wind, logged at
10 Hz.  The initial guess is the truth with every coefficient off by +-20% (the seed's Table 1:
many coefficients ended at exactly +-20%, never moved).

1. noise-free: every identified coefficient and every informed combination within 1% of the
   truth? every confounded one flagged?
   Each method twice: with the default options (which tell the filter the data have the
   default measurement and process noise), and told the data are noise-free (meas_std and
   state_q at 1e-3 of ident.ekf's defaults, as bench/bench_ident.py --checks).
2. the default measurement noise (sim.noise.NoiseModel()): identified linear coefficients
   within 3%, nonlinear within 15%; 95% intervals of the default method covering the truth,
   over 20 noise seeds -- on the issue's trials, with the median reported std of each linear
   coefficient next to its misses, and again on ident.trials.informative_set (the issue's
   trials plus the extra trials ident.advice recommends, their noise with their own seeds).
   "Identified" is always the status of each result's own identifiability analysis.
3. issue 14's three bars on each noisy block (ident.accuracy), against the bound ident.identifiability
   computes for the noise-free trial set at the truth, with and without the prior: calibration
   (pooled 95 % coverage 90-99 % over >= 400 intervals; rms(error) / mean(reported std) 0.75-1.33
   for every identified coefficient and informed combination), efficiency (rms error <= 1.25 x the
   prior-free bound for output error, 1.5 x for the EKF) and design (the stated chance that an
   efficient estimator meets 3 % / 15 %, against the measured pass rate and its binomial range).

    python -m bench.study_consistency [--seeds 20] [--methods ekf,oe] [--noisy-methods (default: --methods)]
                                      [--extended pitch,pitch+crosswind]
                                      [--quick] [--no-record] [--scheduler ADDRESS | --workers N]

With ``--scheduler`` (a running Dask cluster) or ``--workers N`` (a local one) the
identifications (each noise-free variant, each noisy seed) run as tasks on the cluster
(ident.cluster); every task has its own seed, so the tables are those of the serial run, to the
last digit, except the timing columns.
"""
from __future__ import annotations

if __name__ == "__main__":    # one BLAS thread, as on Dask's workers: the same digits serially and on a cluster
    from ident.cluster import one_blas_thread
    one_blas_thread()

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import math

import numpy as np

import ident
import ident.api
from ident.cluster import Cluster, add_cluster_args, cluster_from_args
from ident import accuracy
from ident.ekf import DEFAULT_MEAS_STD, DEFAULT_STATE_Q
from ident.report import write_report
from ident.trials import fit_set, informative_set, reference_model
from sim.noise import NoiseModel

Z95 = 1.959963984540054


def is_linear(model, name) -> bool:
    """Degree at most one in the motion variables and the rudder angle (u, v, r, ua, va, beta,
    delta), no |.| factor: X_Au, X_Hu, Y_Av, Y_Hv, N_Av, N_Ar, N_Hv, N_Hr, N_Hbeta, C_R1, C_R4."""
    return accuracy.is_linear({t.name: t for t in model.terms}[name])


def initial_guess(truth, seed=1):
    rng = np.random.default_rng(seed)
    return truth.with_coefficients(truth.theta * (1 + 0.2 * rng.choice([-1.0, 1.0], truth.theta.size)), name="guess")


def judge(res, truth):
    """Per coefficient (identified ones) and per informed combination: relative error."""
    A = res.identifiability
    names = list(res.names)
    grouped = {m for g in A["groups"] for m in g["members"]}
    rows = []
    for n in res.free:
        k = names.index(n)
        st = A["status"][n]
        rel = (res.theta[k] - truth.theta[k]) / truth.theta[k]
        cover = abs(res.theta[k] - truth.theta[k]) <= Z95 * res.std[k]
        an = list(A.get("names", []))
        j = an.index(n) if n in an else None
        ratio = A["posterior_over_prior"][j] if j is not None else float("nan")
        ana = A["posterior_std"][j] / abs(truth.theta[k]) if j is not None else float("nan")
        rows.append({"name": n, "status": st, "rel": rel, "cover": cover, "linear": is_linear(truth, n),
                     "rel_std": res.std[k] / abs(truth.theta[k]), "ratio": ratio, "ana_std": ana,
                     # the Fisher analysis alone would call it identified; the method's own std lowered it
                     "lowered": st == "not identified" and n not in grouped and ratio <= A.get("r_max", 0.3)})
    combos = []
    for g in A["groups"]:
        for j, c in enumerate(g["combinations"]):
            tv = sum(w * truth.coefficients[n] for n, w in c["weights"].items())
            combos.append({"expr": c["expression"], "informed": c["informed"], "rel": (c["estimate"] - tv) / tv,
                           "cover": abs(c["estimate"] - tv) <= Z95 * c["std"], "rel_std": c["std"] / abs(tv),
                           "key": f"{'/'.join(g['members'])} #{j + 1}"})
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


TIGHT = {"meas_std": {c: 1e-3 * v for c, v in DEFAULT_MEAS_STD.items()},
         "state_q": {c: 1e-3 * v for c, v in DEFAULT_STATE_Q.items()}}

EXTENDED = {   # label -> (description, trial-set maker with noise and seed)
    "pitch": ("the issue's four trials + the calm identification input with pitch changes (240 s)",
              lambda m, noise, seed: informative_set(m, noise, seed, crosswind_zigzag=False)),
    "pitch+crosswind": ("the issue's four trials + the calm identification input with pitch changes (240 s) "
                        "+ a 15/15 zig-zag in a 10 m/s crosswind from 90 deg",
                        lambda m, noise, seed: informative_set(m, noise, seed, crosswind_zigzag=True)),
}


def _pct(x) -> str:
    return f"{100 * x:+.3f}%"


def noise_free_task(args):
    """noise_free of one (truth, guess, logs, method, label, options, report): a cluster task."""
    return noise_free(*args)


def noise_free(truth, guess, logs, method, label, options, report=None):
    """One noise-free identification: (table row, combination lines, summary line, printed text)."""
    t0 = time.perf_counter()
    res = ident.identify(logs, method=method, options=options, base_model=guess)
    dt = time.perf_counter() - t0
    rows, combos = judge(res, truth)
    idn = [r for r in rows if r["status"] == "identified"]
    ok = [r for r in idn if abs(r["rel"]) <= 0.01]
    ci = [c for c in combos if c["informed"]]
    cok = [c for c in ci if abs(c["rel"]) <= 0.01]
    flagged = sorted({n for g in res.identifiability["groups"] for n in g["members"]})
    notid = sorted(r["name"] + ("*" if r["lowered"] else "") for r in rows if r["status"] == "not identified")
    worst = max(idn, key=lambda r: abs(r["rel"])) if idn else None
    outside = [r for r in idn if abs(r["rel"]) > 0.01]
    if outside:
        worst_txt = "outside 1%: " + ", ".join(f"{r['name']} {100 * r['rel']:+.2f}% (post./prior {r['ratio']:.2g})"
                                               for r in outside)
    else:
        worst_txt = f"worst {worst['name']} {100 * worst['rel']:+.3f}%" if worst else "—"
    text = [f"noise-free {method}, {label}: {dt:.1f} s; identified {len(ok)}/{len(idn)} within 1%; "
            f"combinations {len(cok)}/{len(ci)} within 1%; flagged {flagged}"]
    text += [f"   {r['name']:8s} {r['status']:15s} {100 * r['rel']:+9.4f}%  post./prior {r['ratio']:.3f}" for r in rows]
    text += [f"   {c['expr']:20s} informed={c['informed']} {100 * c['rel']:+9.4f}%" for c in combos]
    met = len(ok) == len(idn) and len(cok) == len(ci)
    row = (f"| {method} | {label} | {dt:.1f} | {len(idn)} | {len(ok)} | {len(ci)} | {len(cok)} | "
           f"{'**yes**' if met else 'no'} | {', '.join(flagged) or 'none'} | {', '.join(notid) or 'none'} | "
           f"{worst_txt} |")
    bad = [f"{r['name']} {100 * r['rel']:+.2f}%" for r in outside] + \
          [f"{c['expr']} {100 * c['rel']:+.2f}%" for c in ci if abs(c["rel"]) > 0.01]
    summary = (f"- noise-free, {method}, {label}: {len(ok)}/{len(idn)} identified and {len(cok)}/{len(ci)} informed "
               f"combinations within 1% -- bar {'met' if met else 'not met (' + ', '.join(bad) + ')'}; "
               f"confounded flagged: {', '.join(flagged) or 'none'}")
    clines = [f"{method}, {label}: " + "; ".join(
        f"{c['expr']} {_pct(c['rel'])} ({'informed' if c['informed'] else 'not informed'})" for c in combos)]
    if report:
        write_report(res, report, truth=truth, title=f"Consistency (noise-free, {method}, {label})")
    return row, clines, summary, "\n".join(text)


def _expected_misses(stds, bound) -> float:
    """Expected number of |error| > bound over the seeds if each error were N(0, reported std^2)."""
    return float(sum(math.erfc(bound / (s * math.sqrt(2.0))) for s in stds if s > 0))


def noisy_seed(args):
    """One noisy identification, (truth, guess, make_logs, seed, method) -> judge's (rows, combos):
    the noise of seed s from its own seed (100 s), whatever order the seeds run in."""
    truth, guess, make_logs, s, method = args
    res = ident.identify(make_logs(truth, NoiseModel(), 100 * s), method=method, base_model=guess)
    return judge(res, truth)


def design_bound(truth, guess, make_logs):
    """The analysis of the noise-free trial set at the truth (ident.identifiability: default noise,
    each trial's initial state unknown, the prior identify gives the guess: prior_fraction 0.5 of
    |guess|) and its design (ident.accuracy.design, bars relative to the truth): the bound with and
    without the prior, and the chance that an efficient estimator meets 3 % / 15 %."""
    from ident.identifiability import analyse
    free = [n for n, v in guess.coefficients.items() if v != 0.0]
    prior = {n: 0.5 * abs(guess.coefficients[n]) for n in free}
    a = analyse(truth, make_logs(truth, None, 0), free=free, prior_std=prior, residual_noise=False).to_dict()
    return a, accuracy.design(a, truth, samples=200_000, scale=dict(truth.coefficients))


def statistical_bars(truth, a, design, method, per_coef, per_combo, design_pass, seeds) -> tuple:
    """Issue 14's three bars over the seeds (ident.accuracy): calibration (pooled 95 % coverage of
    identified coefficients and informed combinations; rms(error) / mean(reported std) of each),
    efficiency (rms error / the Cramer-Rao bound of ``a``, prior-free and with the prior), design
    (the stated chance against the measured pass rate on the design's identified coefficients).
    Returns (markdown lines, summary text)."""
    names = list(a["names"])
    pf = accuracy.prior_free_cov(a)
    wp = accuracy.analysis_cov(a)
    samples = {n: list(zip(pc["rel"], pc["std"])) for n, pc in per_coef.items()}
    samples.update({f"{k}: {c['expr']}": list(zip(c["rel"], c["std"])) for k, c in per_combo.items()})
    cal = accuracy.calibration(samples)
    rel = {n: abs(truth.coefficients[n]) for n in names}
    b_pf = {n: math.sqrt(max(pf[i, i], 0.0)) / rel[n] for i, n in enumerate(names)}
    b_wp = {n: math.sqrt(max(wp[i, i], 0.0)) / rel[n] for i, n in enumerate(names)}
    factor = accuracy.EFFICIENCY_BAR.get(method, 1.25)
    eff = accuracy.efficiency({n: pc["rel"] for n, pc in per_coef.items()}, b_pf, factor)
    lo, hi = accuracy.binomial_interval(seeds, design["probability"])
    k = sum(design_pass)
    lo_pf, hi_pf = accuracy.binomial_interval(seeds, design["probability_prior_free"])
    cal_ok, eff_ok = cal["ok"], all(e["ok"] for e in eff.values())
    # the chance that an exactly efficient and calibrated estimator meets the per-coefficient bars
    # with this many seeds (ident.accuracy.seed_bars_chance, over the coefficients judged here)
    kk = [names.index(n) for n in per_coef if n in names]
    chance = accuracy.seed_bars_chance(pf[np.ix_(kk, kk)], seeds, factor)
    agree = lo <= k <= hi
    r_lo, r_hi = accuracy.RATIO_RANGE
    c_lo, c_hi = accuracy.COVERAGE_RANGE
    out = ["#### The three bars (issue 14; ident.accuracy)", "",
           f"Bound: `ident.identifiability.analyse` of the noise-free trials at the truth (default noise, initial "
           f"states unknown, prior 50 % of the guess as identify has it), \"with prior\" its posterior std, "
           f"\"prior-free\" the inverse Fisher information with the confounded groups' unresolved directions "
           f"left out (ident.accuracy.prior_free_cov). Errors and stds in % of the true value.", "",
           f"- **Calibration** (pooled 95 % coverage in {100 * c_lo:.0f}-{100 * c_hi:.0f} % over >= "
           f"{accuracy.MIN_INTERVALS} intervals; rms(error)/mean(reported std) in {r_lo}-{r_hi} for each): coverage "
           f"**{100 * cal['coverage']:.1f} %** ({cal['covered']}/{cal['intervals']}) -- "
           f"{'met' if cal['coverage_ok'] else 'NOT met'}; ratios outside {r_lo}-{r_hi}: "
           + (", ".join(f"{q} {r:.2f}" for q, r in cal["ratios"].items() if not cal["ratios_ok"][q]) or "none")
           + f" -- calibration bar **{'met' if cal_ok else 'not met'}** (an exactly efficient, calibrated estimator "
           f"has every one of these {len(kk)} coefficients' ratios inside {r_lo}-{r_hi} in "
           f"{100 * chance['calibration_ratios']:.0f} % of {seeds}-seed studies; the combinations lower it further)",
           f"- **Efficiency** (rms error <= {factor:g} x the prior-free bound, every identified coefficient): "
           + ("every coefficient within" if eff_ok else "outside: " + ", ".join(
               f"{n} {e['ratio']:.2f}x" for n, e in eff.items() if not e["ok"]))
           + f"; worst {max(eff.items(), key=lambda kv: kv[1]['ratio'])[0]} "
           f"{max(e['ratio'] for e in eff.values()):.2f}x -- efficiency bar **{'met' if eff_ok else 'not met'}** "
           f"(an exactly efficient estimator meets it in {100 * chance['efficiency']:.0f} % of {seeds}-seed studies)",
           f"- **Design** (3 % / 15 % on the {len(design['identified'])} coefficients the analysis identifies): stated "
           f"chance {100 * design['probability']:.1f} % with the prior ({100 * design['probability_prior_free']:.1f} % "
           f"prior-free); measured **{k}/{seeds}** seeds; 95 % binomial range of the count {lo}-{hi} (prior-free "
           f"{lo_pf}-{hi_pf}) -- {'agrees' if agree else 'does NOT agree'}; "
           f"{'at least' if design['probability'] >= accuracy.DESIGN_TARGET else 'below'} the "
           f"{100 * accuracy.DESIGN_TARGET:.0f} % target",
           "", "| identified coefficient | bar | seeds | rms error | mean reported std | rms/mean std | bound with prior "
           "| prior-free bound | rms / prior-free bound | rms / bound with prior | P(meets bar) |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for n, pc in per_coef.items():
        e = eff[n]
        dc = design["coefficients"].get(n)
        p_bar = "—" if dc is None else f"{100 * dc['p']:.1f}%"
        out.append(f"| {n} | {100 * (0.03 if pc['linear'] else 0.15):g}% | {len(pc['rel'])} | {100 * e['rms']:.2f}% | "
                   f"{100 * np.mean(pc['std']):.2f}% | {cal['ratios'][n]:.2f}{'' if cal['ratios_ok'][n] else ' **x**'} | "
                   f"{100 * b_wp[n]:.2f}% | {100 * b_pf[n]:.2f}% | {e['ratio']:.2f}{'' if e['ok'] else ' **x**'} | "
                   f"{e['rms'] / b_wp[n]:.2f} | {p_bar} |")
    for key, c in per_combo.items():
        q = f"{key}: {c['expr']}"
        e = np.array(c["rel"])
        out.append(f"| {c['expr']} (combination) | — | {len(e)} | {100 * np.sqrt(np.mean(e ** 2)):.2f}% | "
                   f"{100 * np.mean(c['std']):.2f}% | {cal['ratios'][q]:.2f}{'' if cal['ratios_ok'][q] else ' **x**'} "
                   f"| — | — | — | — | — |")
    summary = (f"calibration {'met' if cal_ok else 'NOT met'} (coverage {100 * cal['coverage']:.1f} % of "
               f"{cal['intervals']}; ratios outside: "
               + (", ".join(f"{q.split(':')[0]} {r:.2f}" for q, r in cal["ratios"].items() if not cal["ratios_ok"][q])
                  or "none")
               + f"), efficiency {'met' if eff_ok else 'NOT met'} (<= {factor:g}x prior-free bound; worst "
               f"{max(eff.items(), key=lambda kv: kv[1]['ratio'])[0]} {max(e['ratio'] for e in eff.values()):.2f}x), "
               f"design: stated {100 * design['probability']:.1f} % (prior-free {100 * design['probability_prior_free']:.1f} %), "
               f"measured {k}/{seeds} ({'agrees' if agree else 'does NOT agree'}, range {lo}-{hi}); "
               f"an exactly efficient, calibrated estimator meets the ratio bars in "
               f"{100 * chance['calibration_ratios']:.0f} % (calibration) and {100 * chance['efficiency']:.0f} % "
               f"(efficiency) of {seeds}-seed studies")
    return out + [""], summary


def noisy_block(truth, guess, make_logs, seeds, method, title, extra_note="", short="", cluster=None):
    """``seeds`` noisy identifications (noise seed 100 s for seed s), on ``cluster`` (serially by
    default): (markdown lines, summary line)."""
    lin_ok = lin_n = nl_ok = nl_n = cov_ok = cov_n = 0
    per_seed, misses, per_coef, lowered, per_combo, design_pass = [], {}, {}, {}, {}, []
    seeds_ok = 0
    t0 = time.perf_counter()
    a_truth, design = design_bound(truth, guess, make_logs)
    bar_of = design["bars"]
    print(f"{title}: {accuracy.design_text(design)}", flush=True)
    judged = (cluster or Cluster()).map(noisy_seed, [(truth, guess, make_logs, s, method) for s in range(seeds)],
                                        label=f"{short or title}: seeds")
    for s, (rows, combos) in enumerate(judged):
        by_name = {r["name"]: r for r in rows}
        design_pass.append(all(abs(by_name[n]["rel"]) <= bar_of[n] for n in design["identified"]))
        c1 = c2 = 0
        for r in rows:
            if r["lowered"]:
                lowered[r["name"]] = lowered.get(r["name"], 0) + 1
            if r["status"] != "identified":
                continue
            bound = 0.03 if r["linear"] else 0.15
            good = abs(r["rel"]) <= bound
            if r["linear"]:
                lin_n += 1
                lin_ok += good
            else:
                nl_n += 1
                nl_ok += good
            pc = per_coef.setdefault(r["name"], {"linear": r["linear"], "rel": [], "std": [], "ana": [], "cover": 0})
            pc["rel"].append(float(r["rel"]))
            pc["std"].append(float(r["rel_std"]))
            pc["ana"].append(float(r["ana_std"]))
            pc["cover"] += bool(r["cover"])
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
                pk = per_combo.setdefault(c["key"], {"expr": c["expr"], "rel": [], "std": []})
                pk["rel"].append(float(c["rel"]))
                pk["std"].append(float(c["rel_std"]))
        per_seed.append(c2 / max(c1, 1))
        seeds_ok += all((abs(r["rel"]) <= (0.03 if r["linear"] else 0.15)) for r in rows if r["status"] == "identified")
        print(f"{title} seed {s}: coverage of identified {c2}/{c1}; misses so far "
              f"{sum(len(v) for v in misses.values())}", flush=True)
    dt = time.perf_counter() - t0
    out = [f"### {title}", ""]
    if extra_note:
        out += [extra_note, ""]
    if seeds == 0:
        return out + ["- no seeds run (--seeds 0)", ""], f"- noise, {short}: no seeds run"
    cover = cov_ok / max(cov_n, 1)
    print(f"{title} ({method}, {seeds} seeds, {dt:.0f} s): linear within 3%: {lin_ok}/{lin_n}; nonlinear within "
          f"15%: {nl_ok}/{nl_n}; 95% interval coverage {cover:.3f} ({cov_ok}/{cov_n})", flush=True)
    out += [f"- identified linear coefficients within 3%: **{lin_ok}/{lin_n}** (over all seeds)",
            f"- identified nonlinear coefficients within 15%: **{nl_ok}/{nl_n}**",
            f"- 95% intervals covering the truth (identified coefficients and informed combinations): "
            f"**{100 * cover:.1f}%** ({cov_ok}/{cov_n}); per seed (identified coefficients) min "
            f"{100 * min(per_seed):.0f}%, max {100 * max(per_seed):.0f}%",
            f"- seeds in which every identified linear coefficient is within 3% and every nonlinear one within "
            f"15%: **{seeds_ok}/{seeds}**",
            f"- time for {seeds} identifications: {dt:.0f} s",
            "- outside their bound (coefficient: errors in % over the seeds where it was identified): "
            + ("; ".join(f"{n}: {', '.join(v)}" for n, v in sorted(misses.items())) or "none"),
            "- identified by the Fisher analysis alone but not by the method's own std, so reported \"not "
            "identified\" and not held to a bar (coefficient: seeds): "
            + (", ".join(f"{n}: {c}" for n, c in sorted(lowered.items())) or "none"), "",
            "Linear coefficients (bar 3%): the misses against what the method itself reports. \"expected "
            "misses\" = sum over the seeds of P(|error| > 3%) for an error N(0, reported std^2); \"analysis std\" "
            "= the posterior std of the result's own identifiability analysis (Fisher information of these trials "
            "at the estimate, prior 50%, default noise, each trial's initial state unknown as the estimators have it), i.e. what the data allow.", "",
            "| linear coefficient | seeds identified | misses of 3% | expected misses | median reported std | "
            "median analysis std | rms error | 95% interval covers |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for n, pc in per_coef.items():
        if not pc["linear"]:
            continue
        rel, std = np.array(pc["rel"]), np.array(pc["std"])
        out.append(f"| {n} | {len(rel)} | {int(np.sum(np.abs(rel) > 0.03))} | {_expected_misses(std, 0.03):.1f} | "
                   f"{100 * np.median(std):.2f}% | {100 * np.median(pc['ana']):.2f}% | "
                   f"{100 * np.sqrt(np.mean(rel ** 2)):.2f}% | {pc['cover']}/{len(rel)} |")
    nl_miss = [n for n, pc in per_coef.items() if not pc["linear"] and n in misses]
    if nl_miss:
        out += ["", "Nonlinear coefficients with misses (bar 15%): " + "; ".join(
            f"{n}: {len(misses[n])} of {len(per_coef[n]['rel'])} seeds, median reported std "
            f"{100 * np.median(per_coef[n]['std']):.1f}% (analysis std {100 * np.median(per_coef[n]['ana']):.1f}%), "
            f"expected misses {_expected_misses(per_coef[n]['std'], 0.15):.1f}" for n in nl_miss)]
    bars_md, bars_summary = statistical_bars(truth, a_truth, design, method, per_coef, per_combo, design_pass, seeds)
    out += ["", *bars_md]
    print("\n".join(bars_md), flush=True)
    summary = (f"- noise, {short}: {bars_summary}; the old bars: linear {lin_ok}/{lin_n} within 3% (bar {'met' if lin_ok == lin_n else 'not met'}), "
               f"nonlinear {nl_ok}/{nl_n} within 15% (bar {'met' if nl_ok == nl_n else 'not met'}), 95% coverage "
               f"{100 * cover:.1f}% (bar >= 90%: {'met' if cover >= 0.9 else 'not met'}); every bar in "
               f"{seeds_ok}/{seeds} seeds; misses: "
               + (", ".join(f"{n} {len(v)}" for n, v in sorted(misses.items())) or "none"))
    return out + [""], summary


ROOT = Path(__file__).resolve().parent.parent


def _git(*args) -> str:
    try:
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    except OSError:
        return ""


def code_state() -> tuple:
    """(HEAD, diff of the working tree in ident/ and sim/ against HEAD): what this run computes with."""
    return _git("rev-parse", "HEAD"), _git("diff", "HEAD", "--", "ident", "sim")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--methods", default="ekf,oe", help="methods for the noise-free part")
    ap.add_argument("--noisy-methods", default=None,
                    help="methods of the noisy seeds (default: --methods), the default method (ekf) first")
    ap.add_argument("--extended", default="pitch,pitch+crosswind",
                    help=f"noisy blocks on ident.trials.informative_set, comma list of {sorted(EXTENDED)} ('' none)")
    ap.add_argument("--tight-passes", type=int, default=3, help="EKF passes of the 'told noise-free' runs")
    ap.add_argument("--quick", action="store_true", help="2 seeds, EKF only, no record (checks the code)")
    ap.add_argument("--no-record", action="store_true", help="do not write docs/benchmarks.md")
    ap.add_argument("--report", default=None, help="write the noise-free report of the first method here")
    add_cluster_args(ap)
    a = ap.parse_args(argv)
    a.noisy_methods = a.methods if a.noisy_methods is None else a.noisy_methods
    if a.seeds < 0:
        ap.error("--seeds must be >= 0")
    if a.quick:
        a.seeds, a.methods, a.no_record = min(a.seeds, 2), "ekf", True
    extended = [e for e in a.extended.split(",") if e]
    for e in extended:
        if e not in EXTENDED:
            ap.error(f"unknown --extended {e!r}; known: {sorted(EXTENDED)}")
    with cluster_from_args(a) as cluster:
        return study(a, argv, extended, cluster)


def study(a, argv, extended, cluster):
    t_all, load0 = time.perf_counter(), os.getloadavg()
    head0, dirty0 = code_state()
    print(f"running the identifications {cluster.describe()}", flush=True)
    truth = reference_model()
    guess = initial_guess(truth)
    out = ["Truth: `ident.trials.reference_model()` (seed structure, fixed coefficients); trials: 5/5, 15/15, "
           "25/25 zig-zags and a 25 deg turning circle in a steady 10 m/s wind from 45 deg, 10 Hz; initial "
           "guess: every coefficient off by +-20%; statuses (identified / combination / not identified) from "
           "ident.identifiability on each result, as `identify` returns them.", ""]
    logs = fit_set(truth)
    out += structural_facts(truth, logs)
    # 1. noise-free
    tight = {**TIGHT, "passes": a.tight_passes}
    variants = [("default", None),
                (f"told noise-free, hold linear, {a.tight_passes} passes", tight),
                (f"told noise-free, hold staircase, {a.tight_passes} passes", {**tight, "hold": "staircase"})]
    if "noise" in set(ident.api.IdentifyOptions.model_fields):
        variants.append(("noise estimated from the logs (noise=\"estimate\"), otherwise default", {"noise": "estimate"}))
    out += ["### Noise-free", "",
            "Default options tell the filter the logs carry the default measurement noise (meas_std) and "
            "process noise (state_q); the next two rows of each method tell it the logs are noise-free "
            "(meas_std and state_q at 1e-3 of ident.ekf's defaults, as `python bench/bench_ident.py --checks`; "
            f"{a.tight_passes} passes{', the default number' if a.tight_passes == 3 else ''}), first with the default control "
            "hold (linear interpolation between the 10 Hz samples), then with hold \"staircase\" (the simulator's "
            "own 0.02 s steps rebuilt from the log), so the two differ only in the discretisation. "
            "A last row (where identify has the option) lets identify estimate the measurement noise from the logs "
            "(noise=\"estimate\"), state_q default. "
            "The statuses are each result's identifiability analysis as `identify` returns it: the Fisher analysis "
            "with the meas_std the result used (told noise-free it can call more coefficients identified, and each "
            "of them is then held to the 1% bar), with \"identified\" lowered to \"not identified\" where the "
            "method's own posterior/prior std exceeds 0.3. post./prior: the Fisher analysis' posterior/prior std "
            "ratio (identified at <= 0.3).", "",
            "| method | options | time [s] | identified | within 1% | combinations informed | within 1% | "
            "bar met | flagged (confounded groups) | not identified (*: by the method's own std only) | identified outside 1% (else the worst) |",
            "|---|---|---:|---:|---:|---:|---:|---|---|---|---|"]
    combo_lines, summary = [], []
    methods = [m for m in a.methods.split(",") if m]
    tasks = [(truth, guess, logs, method, label, opts,
              a.report if (a.report and method == methods[0] and opts is None) else None)
             for method in methods for label, opts in variants]
    for row, cl, sm, text in cluster.map(noise_free_task, tasks, label="noise-free identifications"):
        print(text, flush=True)
        out.append(row)
        combo_lines += cl
        summary.append(sm)
    out += ["", "Error of every combination of the confounded groups (estimate vs the truth's combination):", ""]
    out += [f"- {c}" for c in combo_lines] + [""]
    # 2. noise, seeds: the default method first (its coverage is the bar), then any others
    for m in [x for x in a.noisy_methods.split(",") if x]:
        lines, sm = noisy_block(truth, guess, lambda mod, noise, seed: fit_set(mod, noise=noise, seed=seed), a.seeds,
                                m, f"Default measurement noise, {a.seeds} seeds, method {m} (default options), the "
                                "issue's trials", "Noise seeds 100 s .. 100 s + 3 for seed s (ident.trials.fit_set).",
                                f"{m}, {a.seeds} seeds, the issue's four trials", cluster=cluster)
        out += lines
        summary.append(sm)
        for e in extended:
            desc, make = EXTENDED[e]
            lines, sm = noisy_block(truth, guess, make, a.seeds, m,
                                    f"Default measurement noise, {a.seeds} seeds, method {m} (default options), {desc}",
                                    f"`ident.trials.informative_set` ({e}): the same noisy logs of the four issue "
                                    "trials (seeds 100 s .. 100 s + 3) plus the extra trial(s) ident.advice ranks "
                                    "best, their noise with their own seeds (100 s + 4, 100 s + 5). Same initial "
                                    "guess, same bars; statuses again from each result's identifiability analysis.",
                                    f"{m}, {a.seeds} seeds, informative_set ({e})", cluster=cluster)
            out += lines
            summary.append(sm)
    dt_all = time.perf_counter() - t_all
    out += [f"Whole study: {dt_all / 60:.1f} min; load average (1, 5, 15 min) at the start "
            f"{', '.join(f'{x:.2f}' for x in load0)}, at the end {', '.join(f'{x:.2f}' for x in os.getloadavg())}."]
    k = out.index("") + 1      # the summary right after the first paragraph
    out[k:k] = ["### Summary of this run (bars: every identified coefficient of every seed; details below)", "",
                *summary, ""]
    head1, dirty1 = code_state()
    changed = bool(head0 and head1) and (bool(_git("diff", head0, head1, "--", "ident", "sim")) or dirty0 != dirty1)
    out += [f"Code: commit {head0[:7]}" + (" with uncommitted changes in ident/ or sim/" if dirty0 else "")
            + " at the start of the run" + ("; ident/ or sim/ CHANGED during the run" if changed else
                                              ", unchanged in ident/ and sim/ until its end") + "."]
    body = "\n".join(out)
    print(body)
    if changed:
        print("not recorded: ident/ or sim/ changed during the run; run again")
        return body
    if a.no_record:
        print("(not recorded: --quick / --no-record)")
        return body
    try:
        from bench._record import record
        record("ident consistency study", body, "python -m bench.study_consistency " + " ".join(argv))
    except Exception as e:  # noqa: BLE001
        print("could not record:", e)
    return body


if __name__ == "__main__":
    main()
