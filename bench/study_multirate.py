"""What sensors at different rates cost the identification (trial logs with empty cells).

The issue's four trials (ident.trials.fit_set: 5/5, 15/15, 25/25 zig-zags and a 25 deg turning
circle in 10 m/s from 45 deg, reference craft, default measurement noise) logged at 10 Hz, then
thinned as slower sensors would log them (sim.triallog.with_channel_rates), identified with the
EKF (default options, identifiability analysis on) over several noise seeds.  Per sensor set:
how many coefficients the analysis calls identified, their median error, the share of their 95 %
intervals that cover the truth, and the mean time of one identification.

    python -m bench.study_multirate [--seeds 5] [--no-record]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np

import ident
from ident.trials import fit_set, reference_model
from sim.noise import NoiseModel
from sim.triallog import with_channel_rates

SENSORS = [
    ("every channel at 10 Hz", None),
    ("positions 1 Hz, velocities 2 Hz; heading, yaw rate 10 Hz", {"x": 1.0, "u": 2.0}),
    ("positions and velocities 1 Hz; heading, yaw rate 10 Hz", {"x": 1.0, "u": 1.0}),
    ("positions 1 Hz, heading 10 Hz, yaw rate 10 Hz; no u, v", {"x": 1.0, "drop_uv": True}),
]


def thin(log, spec):
    if spec is None:
        return log
    spec = dict(spec)
    if spec.pop("drop_uv", False):
        log = log.copy(u=None, v=None)
    return with_channel_rates(log, spec) if spec else log


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--no-record", action="store_true")
    a = ap.parse_args(argv)
    m = reference_model()
    rows = []
    for label, spec in SENSORS:
        n_id, errs, cover, total, times = [], [], 0, 0, []
        for seed in range(a.seeds):
            logs = [thin(lg, spec) for lg in fit_set(m, NoiseModel(), seed=100 * seed)]
            t0 = time.perf_counter()
            res = ident.identify(logs, method="ekf", base_model=m)
            times.append(time.perf_counter() - t0)
            st = res.identifiability["status"]
            names = list(res.names)
            ids = [n for n in res.free if st[n] == "identified"]
            n_id.append(len(ids))
            for n in ids:
                i = names.index(n)
                truth = m.coefficients[n]
                errs.append(100.0 * abs(res.theta[i] / truth - 1.0))
                cover += abs(res.theta[i] - truth) <= 1.96 * res.std[i]
                total += 1
        rows.append((label, statistics.median(n_id), float(np.median(errs)), 100.0 * cover / max(1, total),
                     statistics.mean(times)))
        print(f"{label}: identified {rows[-1][1]:g} (median over seeds), median error {rows[-1][2]:.2f} %, "
              f"95 % coverage {rows[-1][3]:.1f} %, {rows[-1][4]:.1f} s per identification", flush=True)
    lines = ["| sensors | identified (median) | median error of the identified | 95 % coverage | time [s] |",
             "|---|---:|---:|---:|---:|"]
    lines += [f"| {r[0]} | {r[1]:g} | {r[2]:.2f} % | {r[3]:.1f} % | {r[4]:.1f} |" for r in rows]
    body = (f"The issue's four trials (ident.trials.fit_set), reference craft, default noise, {a.seeds} noise seeds "
            "(100 k), thinned to slower sensors with sim.triallog.with_channel_rates (empty cells in the file); "
            "EKF with default options, 30 free coefficients; 'identified' as the identifiability analysis says "
            "for those samples; errors and coverage over the identified coefficients of every seed.\n\n"
            + "\n".join(lines) + "\n")
    print(body)
    if not a.no_record:
        from bench._record import record
        record("ident multirate sensors", body,
               "python -m bench.study_multirate " + " ".join(argv if argv is not None else sys.argv[1:]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
