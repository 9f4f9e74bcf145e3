"""Information limit of the issue's noisy accuracy bar under other designs of the same four trials.

The consistency study (bench.study_consistency) finds the noisy bar ("identifiable linear
coefficients within 3 %, nonlinear within 15 %") missed on the issue's trials (5/5, 15/15, 25/25
zig-zags and a turning circle in wind) by every estimator, and output error efficient there: the
misses follow from the Fisher information.  This script asks whether another design of *the same
four trials* (log rate, trial length, the turning circle's rudder) would lift the limit: for each
variant, the identifiability analysis' posterior std (ident.identifiability.analyse: reference
craft, noise-free trials linearised at the truth, default measurement noise, prior 50 % of each
coefficient, each trial's initial state unknown) of the coefficients that miss, and the chance
that an efficient unbiased estimator misses its bar in one noise seed, P(|N(0, std^2)| > bar).

    python -m bench.study_information [--no-record] [--scheduler ADDRESS | --workers N]

With ``--scheduler`` or ``--workers`` each variant's analysis is a task on a Dask cluster
(ident.cluster); the table is the serial run's.
"""
from __future__ import annotations

if __name__ == "__main__":    # one BLAS thread, as on Dask's workers: the same digits serially and on a cluster
    from ident.cluster import one_blas_thread
    one_blas_thread()

import argparse
import math
import sys
import time

from ident.cluster import add_cluster_args, cluster_from_args
from ident.identifiability import analyse
from ident.trials import STEADY_WIND, reference_model, turning_trial, zigzag_trial

WATCH = {"C_R1": 3.0, "Y_Av": 3.0, "X_Au": 3.0, "X_Auv": 15.0}    # bar [%] of each watched coefficient


def variants(m):
    zz = lambda a, **k: zigzag_trial(m, a, **k)                       # noqa: E731
    turn = lambda r=25.0, **k: turning_trial(m, r, wind=STEADY_WIND, **k)  # noqa: E731
    base = [zz(5.0), zz(15.0), zz(25.0)]
    return [
        ("the issue's trials as run (10 Hz; zig-zags 300, 140, 108 s; 25 deg turn in 10 m/s from 45 deg)",
         base + [turn()]),
        ("zig-zags twice as long (600, 280, 216 s)",
         [zz(5.0, duration_s=600.0), zz(15.0, duration_s=280.0), zz(25.0, duration_s=216.0), turn()]),
        ("logged at 20 Hz", [zz(a, log_dt=0.05) for a in (5.0, 15.0, 25.0)] + [turn(log_dt=0.05)]),
        ("turning circle at 15 deg rudder", base + [turn(15.0)]),
        ("turning circle at 30 deg rudder", base + [turn(30.0)]),
    ]


def p_miss(std_pct: float, bar_pct: float) -> float:
    return math.erfc(bar_pct / std_pct / math.sqrt(2.0))


def variant_task(args):
    """One variant's analysis, (model, prior, logs) -> (posterior std in % of each WATCH
    coefficient, seconds): a cluster task."""
    m, prior, logs = args
    t0 = time.perf_counter()
    an = analyse(m, logs, free=list(prior), prior_std=prior, residual_noise=False)
    return ({n: 100.0 * an.posterior_std[an.names.index(n)] / abs(m.coefficients[n]) for n in WATCH},
            time.perf_counter() - t0)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--no-record", action="store_true")
    add_cluster_args(ap)
    a = ap.parse_args(argv)
    m = reference_model()
    prior = {n: 0.5 * abs(v) for n, v in m.coefficients.items() if v != 0.0}
    rows = []
    vs = variants(m)
    with cluster_from_args(a) as c:
        done = c.map(variant_task, [(m, prior, logs) for _, logs in vs], label="variants")
    for (name, logs), (std, dt) in zip(vs, done):
        rows.append((name, std, sum(len(lg.t) for lg in logs)))
        print(f"{name}: " + ", ".join(f"{n} {s:.2f}% (P miss {100 * p_miss(s, WATCH[n]):.1f}%)"
                                      for n, s in std.items()) + f"  [{dt:.0f} s]", flush=True)
    head = "| variant | rows | " + " | ".join(f"{n} std (bar {b:g}%) / P(miss) per seed" for n, b in WATCH.items()) + " |"
    lines = [head, "|---|---:|" + "---:|" * len(WATCH)]
    for name, std, n in rows:
        lines.append(f"| {name} | {n} | " + " | ".join(f"{std[c]:.2f}% / {100 * p_miss(std[c], WATCH[c]):.1f}%"
                                                       for c in WATCH) + " |")
    body = ("Reference craft (ident.trials.reference_model), noise-free trials, the identifiability analysis "
            "at the truth (prior 50 %, default measurement noise, initial states unknown). std: posterior "
            "std in % of the coefficient; P(miss): the chance an efficient unbiased estimator misses the "
            "bar in one noise seed.\n\n" + "\n".join(lines) + "\n")
    print(body)
    if not a.no_record:
        from bench._record import record
        record("ident information limit of the noisy bar", body,
               "python -m bench.study_information " + " ".join(argv if argv is not None else sys.argv[1:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
