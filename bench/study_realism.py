"""Realism study: the MMG model identified on trials of the physics model (issue 3, "Done when").

Fit trials, flown with sim.physics (the stand-in for the real craft): 5/5, 15/15, 25/25 zig-zags
and a 25 deg turning circle in a steady 10 m/s wind (ident.trials.fit_set).  Held out: 10/10 and
20/20 zig-zags and a 20 deg turning circle (ident.trials.held_out_set).  Goal: held-out 20/20
overshoot angles within 1.5 deg and the 20 deg tactical diameter within 5% of the physics model.

1. What the structure can represent: the best fit of each structure's regressors to the physics
   forces *along the fit trials* (least squares, exact forces at the logged states) and the
   residual force, binned by speed (the wave-making hump) and by u*v (the hull's air yaw moment).
2. The pipeline: ident.identify on the fit trials, validated on the held-out ones closed loop.
3. Ablation of the variant's extra terms (equation-error fits, bench/_gn.py), to show which
   extension is needed.

    python -m bench.study_realism [--methods ekf] [--figures docs/identification]
                                  [--no-record] [--scheduler ADDRESS | --workers N]

With ``--scheduler`` or ``--workers`` the identifications of part 2 and the fits of part 3 are
tasks on a Dask cluster (ident.cluster); the tables are the serial run's except the times.
"""
from __future__ import annotations

if __name__ == "__main__":    # one BLAS thread, as on Dask's workers: the same digits serially and on a cluster
    from ident.cluster import one_blas_thread
    one_blas_thread()

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ident.cluster import add_cluster_args, cluster_from_args
from ident.trials import fit_set, held_out_set
from ident.validate import validate
from sim import mmg
from sim.mmg import MMGConstants, MMGModel
from sim.physics import PhysicsModel

from ident.make_default import EXTRA_PRIOR, VARIANT, prior_options, start_model  # noqa: E402

from bench import _gn  # noqa: E402  (loaded here: a cluster task gets it by value, ident.cluster)


def constants_of(ph) -> MMGConstants:
    return MMGConstants(mass=ph.params.mass, Iz=ph.params.Iz, propulsion=ph.params.propulsion)


def stack(logs):
    X = np.hstack([np.array([lg.x, lg.y, lg.psi, lg.u, lg.v, lg.r]) for lg in logs])
    C = np.hstack([lg.controls().T for lg in logs])
    W = np.hstack([lg.wind().T for lg in logs])
    return X, C, W


def force_fit(ph, logs, structure):
    """Best least-squares fit of the structure's regressors to the physics forces at the logged
    states; returns (model, residual (3, N), force scale (3,), X, C, W)."""
    X, C, W = stack(logs)
    F = np.array([ph.forces(X[:, k], C[:, k], W[:, k])[0] for k in range(X.shape[1])]).T
    base = MMGModel(np.zeros(len(mmg.STRUCTURES[structure])), constants_of(ph), structure=structure)
    Phi, F0 = base.regressor_batch(X, C, W)
    y = F - F0
    sc = np.sqrt(np.mean(y ** 2, axis=1))
    A = np.concatenate([Phi[i].T / sc[i] for i in range(3)])
    b = np.concatenate([y[i] / sc[i] for i in range(3)])
    col = np.linalg.norm(A, axis=0)
    col[col == 0] = 1.0
    th, *_ = np.linalg.lstsq(A / col, b, rcond=1e-10)
    th = th / col
    res = y - np.einsum("enk,n->ek", Phi, th)
    return base.with_coefficients(th), res, sc, X


def binned(x, y, edges):
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (x >= lo) & (x < hi)
        out.append((lo, hi, int(m.sum()), float(np.sqrt(np.mean(y[m] ** 2))) if m.any() else float("nan"),
                    float(np.mean(y[m])) if m.any() else float("nan")))
    return out


def judge(v):
    zz = next(t for t in v["trials"] if t["name"].startswith("zigzag 20/20"))
    tc = next(t for t in v["trials"] if t["name"].startswith("turning circle 20"))
    c = zz["metrics"]["compare"] if zz.get("metrics") else {}
    d1 = c.get("first_overshoot_deg", {}).get("difference")
    d2 = c.get("second_overshoot_deg", {}).get("difference")
    td = (tc["metrics"]["compare"] if tc.get("metrics") else {}).get("tactical_diameter_m", {})
    ok = (d1 is not None and d2 is not None and abs(d1) <= 1.5 and abs(d2) <= 1.5
          and td.get("relative") is not None and abs(td["relative"]) <= 0.05)
    return d1, d2, td, ok


def fmt_judge(d1, d2, td, ok):
    f = lambda x, s="{:+.2f}": "—" if x is None else s.format(x)  # noqa: E731
    return (f"{f(d1)} | {f(d2)} | {f(td.get('identified'), '{:.0f}')} vs {f(td.get('reference'), '{:.0f}')} "
            f"({f(None if td.get('relative') is None else 100 * td['relative'], '{:+.1f}')}%) | "
            f"{'yes' if ok else 'no'}")


def residual_figure(ph, X_seed_res, X_var_res, X, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    V = np.hypot(X[3], X[4]) / 0.514444
    uv = X[3] * X[4]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(V, X_seed_res[0] / 1e3, ".", ms=1.5, label=f"{mmg.STRUCTURE}")
    ax[0].plot(V, X_var_res[0] / 1e3, ".", ms=1.5, label=VARIANT)
    ax[0].set_xlabel("speed over water [kn]"); ax[0].set_ylabel("X residual: physics - best MMG fit [kN]")
    ax[0].legend(markerscale=8); ax[0].grid(alpha=0.3)
    ax[1].plot(uv, X_seed_res[2] / 1e3, ".", ms=1.5, label=f"{mmg.STRUCTURE}")
    ax[1].plot(uv, X_var_res[2] / 1e3, ".", ms=1.5, label=VARIANT)
    ax[1].set_xlabel("u v [m^2/s^2]"); ax[1].set_ylabel("N residual [kN m]")
    ax[1].legend(markerscale=8); ax[1].grid(alpha=0.3)
    fig.suptitle("Forces along the fit trials the MMG structure cannot represent")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def pipeline_task(args):
    """Part 2, one (structure, method): ident.identify on the fit trials, validated closed loop on
    the held-out ones: the table row (a cluster task)."""
    import ident
    ph, fit, held, st, method = args
    base = start_model(ph, st)
    t0 = time.perf_counter()
    try:
        res = ident.identify(fit, method=method, base_model=base,
                             options={"prior_std": prior_options(base), "identifiability": False})
    except Exception as e:  # noqa: BLE001 - report, go on with the next
        return f"| {st} | {method} | — | failed: {type(e).__name__}: {e} | | | | | |"
    dt = time.perf_counter() - t0
    v = validate(res.model, held, truth=ph)
    j = judge(v)
    z10 = next(t for t in v["trials"] if t["name"].startswith("zigzag 10/10"))
    c10 = (z10.get("metrics") or {}).get("compare", {})
    tc = next(t for t in v["trials"] if t["name"].startswith("turning circle 20"))
    sp = (tc.get("metrics") or {}).get("compare", {}).get("steady_speed_kn", {})
    f10 = " / ".join(f"{c10[k]['identified']:.2f} vs {c10[k]['reference']:.2f}"
                     for k in ("first_overshoot_deg", "second_overshoot_deg") if k in c10)
    fsp = f"{sp['identified']:.1f} / {sp['reference']:.1f}" if sp else "—"
    return f"| {st} | {method} | {dt:.1f} | {fmt_judge(*j)} | {f10} | {fsp} |"


def ablation_task(args):
    """Part 3, one set of hump terms added to the seed structure: the equation-error fit validated
    on the held-out trials, the table row (a cluster task: the structure is registered in the
    process that fits it, and removed after)."""
    ph, fit, held, label, extra = args
    H = {t.name: t for t in mmg.HUMP_TERMS}
    seed_start = start_model(ph, mmg.STRUCTURE)
    name = "ablation-" + "-".join(extra) if extra else mmg.STRUCTURE
    if extra:
        mmg.STRUCTURES[name] = mmg.TERMS + tuple(H[n] for n in extra)
    try:
        m0 = MMGModel(seed_start.coefficients, seed_start.constants, structure=name)
        p = np.array([EXTRA_PRIOR.get(n, 0.2 * abs(m0.coefficients[n])) or 3e4 for n in m0.coefficient_names])
        m = _gn.equation_error_fit(m0, fit, prior_std=p, ridge=1e-2)
        v = validate(m, held, truth=ph)
    finally:
        if extra:
            del mmg.STRUCTURES[name]
    j = judge(v)
    tc = next(t for t in v["trials"] if t["name"].startswith("turning circle 20"))
    sp = (tc.get("metrics") or {}).get("compare", {}).get("steady_speed_kn", {})
    fsp = f"{sp['identified']:.1f} / {sp['reference']:.1f}" if sp else "—"
    return f"| {label} | {fmt_judge(*j)} | {fsp} |"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", default="ekf")
    ap.add_argument("--figures", default="docs/identification")
    ap.add_argument("--no-ablation", action="store_true")
    ap.add_argument("--no-record", action="store_true", help="do not write docs/benchmarks.md")
    add_cluster_args(ap)
    a = ap.parse_args(argv)
    with cluster_from_args(a) as cluster:
        return study(a, argv, cluster)


def study(a, argv, cluster):
    ph = PhysicsModel()
    t0 = time.perf_counter()
    fit, held = fit_set(ph), held_out_set(ph)
    print(f"physics trials flown in {time.perf_counter() - t0:.1f} s")
    out = ["Physics model `lcac-physics-v1` (default parameters); fit trials: 5/5, 15/15, 25/25 zig-zags "
           "and a 25 deg turning circle in a steady 10 m/s wind from 45 deg; held out: 10/10, 20/20 zig-zags "
           "and a 20 deg turning circle, calm; 10 Hz, noise-free. Goal: 20/20 overshoots within 1.5 deg, "
           "20 deg tactical diameter within 5%.", "",
           "### 1. What the structure can represent (best force fit along the fit trials)", "",
           "| structure | terms | rms residual X [kN] | Y [kN] | N [kN m] | 20/20 1st overshoot diff [deg] | "
           "2nd [deg] | tactical diameter [m] | goal met |", "|---|---:|---:|---:|---:|---:|---:|---|---|"]
    fits = {}
    for st in (mmg.STRUCTURE, VARIANT):
        m, res, sc, X = force_fit(ph, fit, st)
        fits[st] = (res, X)
        v = validate(m, held, truth=ph)
        j = judge(v)
        rms = np.sqrt(np.mean(res ** 2, axis=1)) / 1e3
        out.append(f"| {st} | {len(m.theta)} | {rms[0]:.2f} | {rms[1]:.2f} | {rms[2]:.2f} | {fmt_judge(*j)} |")
        print(out[-1], flush=True)
    Vkn = np.hypot(fits[mmg.STRUCTURE][1][3], fits[mmg.STRUCTURE][1][4]) / 0.514444
    out += ["", "X residual of the best fit binned by speed (physics minus MMG; rms / mean, kN): the seed's "
            "polynomials in u cannot follow the wave-making hump the craft drops through when it slows in a turn.",
            "", "| speed [kn] | samples | seed rms | seed mean | variant rms | variant mean |", "|---|---:|---:|---:|---:|---:|"]
    edges = [0, 8, 12, 16, 20, 24, 28, 31]
    bs = binned(Vkn, fits[mmg.STRUCTURE][0][0], edges)
    bv = binned(Vkn, fits[VARIANT][0][0], edges)
    for (lo, hi, n, r1, m1), (_, _, _, r2, m2) in zip(bs, bv):
        out.append(f"| {lo}-{hi} | {n} | {r1 / 1e3:.2f} | {m1 / 1e3:+.2f} | {r2 / 1e3:.2f} | {m2 / 1e3:+.2f} |")
    if a.figures:
        fig = Path(a.figures) / "realism_force_residual.png"
        residual_figure(ph, fits[mmg.STRUCTURE][0], fits[VARIANT][0], fits[mmg.STRUCTURE][1], fig)
        out += ["", f"Figure: `{fig}` (X residual against speed, N residual against u v)."]
    # 2. the pipeline
    out += ["", "### 2. Identified through the pipeline (ident.identify), validated closed loop on held-out trials",
            "", "| structure | method | time [s] | 20/20 1st overshoot diff [deg] | 2nd [deg] | tactical diameter [m] | "
            "goal met | 10/10 overshoots (id. / physics) [deg] | steady turn speed (id. / physics) [kn] |",
            "|---|---|---:|---:|---:|---|---|---|---|"]
    for row in cluster.map(pipeline_task, [(ph, fit, held, st, method) for st in (mmg.STRUCTURE, VARIANT)
                                           for method in a.methods.split(",")], label="identifications"):
        out.append(row)
        print(row, flush=True)
    # 3. ablation
    if not a.no_ablation:
        H = {t.name: t for t in mmg.HUMP_TERMS}
        sets = {"seed": (), "seed + N_Auv, N_Hvv": ("N_Auv", "N_Hvv"),
                "seed + hump terms": ("X_Hw1", "X_Hw1d", "Y_Hw1", "Y_Hw1d", "X_Hw2", "Y_Hw2"),
                "seed + N_Auv + X_Hw1 + Y_Hw1": ("N_Auv", "X_Hw1", "Y_Hw1"),
                "seed + N_Auv + main hump (4)": ("N_Auv", "X_Hw1", "X_Hw1d", "Y_Hw1", "Y_Hw1d"),
                f"{VARIANT} (all 8)": tuple(H)}
        out += ["", "### 3. Ablation of the extension (equation-error least squares, ridge 0.01 toward the start "
                "in prior units; bench/_gn.py)", "",
                "| terms added to the seed | 20/20 1st overshoot diff [deg] | 2nd [deg] | tactical diameter [m] | goal met "
                "| steady turn speed (id. / physics) [kn] |", "|---|---:|---:|---|---|---|"]
        for row in cluster.map(ablation_task, [(ph, fit, held, label, extra) for label, extra in sets.items()],
                               label="ablation fits"):
            out.append(row)
            print(row, flush=True)
    body = "\n".join(out)
    print(body)
    if a.no_record:
        return body
    try:
        from bench._record import record
        record("ident realism study", body, "python -m bench.study_realism " + " ".join(argv or sys.argv[1:]))
    except Exception as e:  # noqa: BLE001
        print("could not record:", e)


if __name__ == "__main__":
    main()
