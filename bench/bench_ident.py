"""Identification speed: the standard set per method, the EKF per step against filterpy,
block-wise against dense covariance prediction.

    python bench/bench_ident.py [--quick]      # speed (section ident-speed)
    python bench/bench_ident.py --checks       # noise-free recovery and coverage (ident-ekf-checks)
    python -m bench.bench_ident --issue14      # issue 14's goals: the CLI, the analysis, advice, imports,
                                               # the EKF step against filterpy (ident-issue14)

Standard set: 5/5, 15/15 and 25/25 zig-zags at 30 kn, 10 Hz logs, generated with the seed's
MMG structure (mmg-3dof-v1) carrying the default model's values, default measurement noise (sim.noise.NoiseModel()), all 30 non-zero coefficients
free, initial guess +20 %.  One core: BLAS threads are set to 1 before numpy is imported.

filterpy comparison (same problem: 35 states = u, v, r, psi + 31 coefficients, 4
measurements u, v, r, psi): filterpy's ExtendedKalmanFilter with ``predict_x`` overridden by
our propagation (the same generated linearisation and RK4, which also fills ``F`` with the
same discrete transition Phi), ``HJacobian``/``Hx`` the same selection, a ``residual`` that
wraps the heading; its own dense predict (F P F^T + Q) and Joseph update (inv(S)).  Both
filters run the same trial from the same initial state and covariance; the final
coefficients and covariance must agree to 1e-9 (relative).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim.manoeuvres import zigzag  # noqa: E402
from sim.mmg import STRUCTURE, STRUCTURES, MMGModel  # noqa: E402
from sim.modelfile import default_model  # noqa: E402
from sim.noise import NoiseModel  # noqa: E402
from sim.triallog import TrialLog  # noqa: E402
from ident import identify  # noqa: E402
from ident.data import STATE_INDEX, initial_dynamic_state, prepare_trial  # noqa: E402
from ident import ekf_kernel  # noqa: E402
from ident.ekf import (AugmentedEKF, FilterSettings, hold_inputs, rk4, trial_delay,  # noqa: E402
                       wrap)


def seed_model():
    """The seed's structure (31 coefficients: 35 filter states with u, v, r, psi) with the
    default model's constants and values (the default model file may use a variant)."""
    d = default_model()
    names = [t.name for t in STRUCTURES[STRUCTURE]]
    co = d.coefficients
    return MMGModel({n: co.get(n, 0.0) for n in names}, d.constants, name="seed-structure", structure=STRUCTURE)


def standard_set(truth, noise=True):
    logs = []
    for k, a in enumerate((5, 15, 25)):
        lg = TrialLog.from_trajectory(zigzag(truth, a), meta={"name": f"zz{a}"})
        logs.append(NoiseModel(seed=k).apply(lg) if noise else lg)
    return logs


def perturbed(truth, factor=1.2):
    th = truth.theta * factor
    return truth.with_coefficients(th)


def time_methods(truth, logs, repeat=1):
    base = perturbed(truth)
    rows = []
    for method, opts in (("ekf", {}), ("ls", {}), ("oe", {"oe_max_nfev": 10})):
        best = math.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            res = identify(logs, method, {"identifiability": False, **opts}, base_model=base)
            best = min(best, time.perf_counter() - t0)
        free = [truth.coefficient_names.index(n) for n in res.free]
        err = np.abs(res.theta[free] / truth.theta[free] - 1)
        rows.append((method, best, len(res.free), float(np.median(err)), res))
    return rows


class _FilterpyEKF:
    """filterpy's ExtendedKalmanFilter driven by our propagation (see the module docstring)."""

    def __init__(self, ours: AugmentedEKF, trial):
        from filterpy.kalman import ExtendedKalmanFilter

        self.ours = ours
        st = ours.settings
        nd, nf = 4, ours.nf
        n = nd + nf
        self.nd, self.n = nd, n
        self.idx = [STATE_INDEX[c] for c in trial.channels]
        m = len(self.idx)
        f = ExtendedKalmanFilter(n, m)
        s, var = initial_dynamic_state(trial, nd)
        Rm = np.diag([st.noise_std[c] ** 2 for c in trial.channels])
        P = np.zeros((n, n))
        for i in range(nd):
            P[i, i] = var[i] if var[i] is not None else Rm[self.idx.index(i), self.idx.index(i)]
        P[nd:, nd:] = ours.Pzz
        f.x = np.concatenate([s, ours.z])
        f.P = P
        f.R = Rm
        self.qs = np.array([st.process_std[c] ** 2 for c in ("u", "v", "r", "psi")])
        self.H = np.zeros((m, n))
        for i, j in enumerate(self.idx):
            self.H[i, j] = 1.0
        self.ipsi = trial.channels.index("psi")
        self.f = f
        self.trial = trial
        delay = trial_delay(trial, st.control_delay_s)
        self.inputs = hold_inputs(trial, st.hold, delay)
        self.lin = ours._lin[nd]
        self.fp = ours._fp
        f.predict_x = self._predict_x

    def _predict_x(self, u=0):
        k, h = self._k, self._h
        ours, nd, n, f = self.ours, self.nd, self.n, self.f
        x = f.x
        th = ours._set_theta(x[nd:])
        s = x[:nd].tolist() + [0.0, 0.0]
        cs, cm, ce, ws, wm, we = self.inputs
        fv, A, phi = self.lin(s[0], s[1], s[2], s[3], cs[k - 1], ws[k - 1], th)
        Ad = np.array(A).reshape(nd, nd)
        B = np.zeros((nd, ours.nf))
        B[:3] = ours._WsM * np.asarray(phi)[ours.free]
        F = np.eye(n)
        F[:nd, :nd] += h * Ad + 0.5 * h * h * Ad @ Ad
        F[:nd, nd:] = (h * np.eye(nd) + 0.5 * h * h * Ad) @ B
        f.F = F
        Q = np.zeros((n, n))
        Q[np.arange(nd), np.arange(nd)] = self.qs * h
        f.Q = Q
        s = rk4(self.fp, s, cs[k - 1], cm[k - 1], ce[k - 1], ws[k - 1], wm[k - 1], we[k - 1], th, h, fv)
        x[:nd] = s[:nd]

    def _residual(self, a, b):
        d = a - b
        d[self.ipsi] = wrap(d[self.ipsi])
        return d

    def run(self):
        f, H = self.f, self.H
        tr = self.trial
        t = tr.t.tolist()

        def HJ(x):
            return H

        def Hx(x):
            return H @ x

        meas = tr.meas
        for k in range(len(t)):
            if k > 0:
                self._k, self._h = k, t[k] - t[k - 1]
                f.predict()
            f.update(meas[k], HJ, Hx, residual=self._residual)
        return f.x[self.nd:].copy(), f.P[self.nd:, self.nd:].copy()


def per_step(truth, log, reps=3):
    """Our filter vs filterpy (same trial, 31 free coefficients, u v r psi measured)."""
    lg = log.copy(x=None, y=None)
    trial = prepare_trial(lg, 0)
    free = list(range(len(truth.theta)))           # 31 coefficients + u, v, r, psi = 35 states
    base = perturbed(truth)
    # prior std: 50 % of the guess; N_Hbeta is 0 in the default model: 5e4 N m/rad
    scale = np.where(base.theta != 0, 0.5 * np.abs(base.theta), 5e4)
    modes = {"compiled": ("block", "numba"), "block": ("block", "numpy"), "dense": ("dense", "numpy")}
    if not ekf_kernel.AVAILABLE:
        modes.pop("compiled")
    res = {k: (math.inf, None, None, 35) for k in (*modes, "filterpy")}
    for _ in range(reps):               # interleaved repeats, best of each: less load noise
        for mode, (cov, kern) in modes.items():
            ekf = AugmentedEKF(truth, free, base.theta, scale, FilterSettings(covariance=cov, kernel=kern))
            t0 = time.perf_counter()
            ekf.run_trial(trial)
            dt = (time.perf_counter() - t0) / len(trial) * 1e6
            res[mode] = (min(dt, res[mode][0]), ekf.z.copy(), ekf.Pzz.copy(), ekf.nf + 4)
        ekf = AugmentedEKF(truth, free, base.theta, scale, FilterSettings(kernel="numpy"))
        fpy = _FilterpyEKF(ekf, trial)
        t0 = time.perf_counter()
        zf, Pf = fpy.run()
        dt = (time.perf_counter() - t0) / len(trial) * 1e6
        res["filterpy"] = (min(dt, res["filterpy"][0]), zf, Pf, ekf.nf + 4)
    return res, len(trial)


def filterpy_generic(n=35, m=4, steps=3000):
    """filterpy's generic predict + update alone (no model), for reference."""
    from filterpy.kalman import ExtendedKalmanFilter
    f = ExtendedKalmanFilter(n, m)
    f.F = np.eye(n) + 1e-3 * np.random.default_rng(0).random((n, n))
    f.Q = 1e-6 * np.eye(n)
    f.R = 1e-3 * np.eye(m)
    H = np.zeros((m, n))
    H[:, :m] = np.eye(m)
    z = np.zeros(m)
    t0 = time.perf_counter()
    for _ in range(steps):
        f.predict()
        f.update(z, lambda x: H, lambda x: H @ x)
    return (time.perf_counter() - t0) / steps * 1e6


def covariance_prediction_only(n=35, nd=4, reps=20000):
    """The covariance prediction alone: block-wise (3 products on the top block row) vs dense."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(n, n))
    P = A @ A.T / n
    Ftop = np.hstack([np.eye(nd) + 0.01 * rng.normal(size=(nd, nd)), 0.01 * rng.normal(size=(nd, n - nd))])
    Phi = np.eye(n)
    Phi[:nd] = Ftop
    Q = 1e-6 * np.eye(n)
    M, Pss = np.empty((nd, n)), np.empty((nd, nd))
    Pb = P.copy()

    def block():
        np.matmul(Ftop, Pb, out=M)
        np.matmul(M, Ftop.T, out=Pss)
        Pb[:nd, :nd] = Pss
        Pb[:nd, nd:] = M[:, nd:]
        Pb[nd:, :nd] = M[:, nd:].T

    def dense():
        return Phi @ P @ Phi.T + Q

    out = {"block": math.inf, "dense": math.inf}
    for _ in range(5):
        for name, fn in (("block", block), ("dense", dense)):
            t0 = time.perf_counter()
            for _ in range(reps // 5):
                fn()
            out[name] = min(out[name], (time.perf_counter() - t0) / (reps // 5) * 1e6)
    return out


def checks(seeds=5):
    """Two checks of the EKF itself (not the statistical studies, which are ident's B2 scripts):
    noise-free recovery with the simulator's own discretisation, and interval coverage."""
    from sim.manoeuvres import turning_circle
    from sim.wind import WindScenario
    from ident.ekf import DEFAULT_MEAS_STD, DEFAULT_STATE_Q
    from ident.trials import fit_set
    truth = seed_model()
    names = truth.coefficient_names
    base = perturbed(truth)
    confounded = ("N_Ar", "N_Hr", "N_Arrr", "N_Hrrr")        # identical regressors: only the sums
    lines = []
    for dt, hold in ((0.1, "zoh"), (0.02, "staircase"), (0.02, "linear")):
        logs = [TrialLog.from_trajectory(zigzag(truth, a, dt=dt)) for a in (5, 15, 25)]
        logs.append(TrialLog.from_trajectory(turning_circle(truth, 25, wind=WindScenario(10, 45), dt=dt)))
        tight = {"meas_std": {c: 1e-3 * v for c, v in DEFAULT_MEAS_STD.items()},
                 "state_q": {c: 1e-3 * v for c, v in DEFAULT_STATE_Q.items()}}
        r = identify(logs, "ekf", {**tight, "hold": hold, "identifiability": False}, base_model=base)
        err = {n: abs(r.theta[names.index(n)] / truth.theta[names.index(n)] - 1) for n in r.free
               if n not in confounded}
        sums = [abs((r.theta[names.index(a)] + r.theta[names.index(b)])
                    / (truth.theta[names.index(a)] + truth.theta[names.index(b)]) - 1)
                for a, b in (("N_Ar", "N_Hr"), ("N_Arrr", "N_Hrrr"))]
        worst = max(err, key=err.get)
        lines.append(f"| {dt:g} s | {hold} | {max(err.values()):.1e} ({worst}) | "
                     f"{sum(e > 0.01 for e in err.values())} | {sums[0]:.1e}, {sums[1]:.1e} |")
        print(lines[-1])
    zs = []
    for seed in range(seeds):
        logs = fit_set(truth, noise=NoiseModel(), seed=100 * seed)
        r = identify(logs, "ekf", {"identifiability": False}, base_model=base)
        zs += [(r.theta[names.index(n)] - truth.theta[names.index(n)]) / r.std[names.index(n)] for n in r.free]
    zs = np.array(zs)
    cover = float(np.mean(np.abs(zs) < 1.96))
    body = "\n".join([
        "Noise-free trials (5/5, 15/15, 25/25 zig-zags, 25 deg turning circle in 10 m/s from 45 deg; "
        "seed structure, 30 free, +20 % start, meas_std and state_q 1e-3 of the defaults, 3 passes), "
        "by simulator step and control hold:", "",
        "| sim step | hold | worst rel. error of the 26 non-confounded | > 1 % | N_r, N_rrr sums |",
        "|---|---|---|---|---|", *lines, "",
        f"Default noise, ident.trials.fit_set, default EKF options, {seeds} seeds: the 95 % intervals "
        f"cover the truth for {100 * cover:.1f} % of {len(zs)} coefficient estimates; rms of "
        f"(estimate - truth)/std = {np.sqrt(np.mean(zs ** 2)):.2f}."])
    print(body)
    return body


def _best(fn, repeat, cpu=None):
    """Best wall time of ``repeat`` calls; with ``cpu`` (a list), the CPU time (this process and
    its children) of that best call is appended to it: the figure that load does not inflate."""
    import resource
    out, best_cpu = math.inf, math.nan
    for _ in range(repeat):
        r0, c0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.process_time()
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        c = time.process_time() - c0 + (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
        if dt < out:
            out, best_cpu = dt, c
    if cpu is not None:
        cpu.append(best_cpu)
    return out


def issue14(repeat=3):
    """Issue 14's goals: the acv-ident command on three 10 Hz zig-zags (whole process), the
    identifiability analysis alone, advice on the four trials, the start-up imports, the EKF
    step against filterpy (best of ``repeat``; load average with every figure)."""
    import subprocess
    import tempfile

    from ident import identifiability
    from ident.advice import advise_result
    from ident.trials import fit_set
    from sim.triallog import write_trial_log
    root = Path(__file__).resolve().parent.parent
    dm = default_model()
    rows = []

    def load():
        return f"{os.getloadavg()[0]:.2f}"

    with tempfile.TemporaryDirectory() as d:
        paths = []
        for k, a in enumerate((5, 15, 25)):
            lg = NoiseModel(seed=k).apply(TrialLog.from_trajectory(zigzag(dm, a), meta={"name": f"z{a}"}))
            paths.append(str(Path(d) / f"z{a}.csv"))
            write_trial_log(lg, paths[-1])
        from sim.triallog import read_trial_log
        nrows = sum(len(read_trial_log(Path(p)).t) for p in paths)
        cmd = [sys.executable, "-m", "ident.cli", "fit", *paths, "--method", "ekf", "--out", str(Path(d) / "m.json"),
               "--no-progress"]
        env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}   # the CLI's own default
        subprocess.run(cmd, cwd=root, env=env, capture_output=True, check=True)          # compiled code cached
        l0, cpu = load(), []
        t_cli = _best(lambda: subprocess.run(cmd, cwd=root, env=env, capture_output=True, check=True), repeat, cpu)
        rows.append(("`acv-ident fit z5.csv z15.csv z25.csv --method ekf --out m.json` (defaults, analysis "
                     f"included; whole process, {nrows} rows)", t_cli, 3.0, l0, cpu[-1]))
        imp = [sys.executable, "-c", "import ident.api"]
        l0 = load()
        t_imp = _best(lambda: subprocess.run(imp, cwd=root, env=env, check=True), repeat, cpu)
        t_py = _best(lambda: subprocess.run([sys.executable, "-c", "pass"], cwd=root, check=True), repeat)
        rows.append(("`python -c 'import ident.api'` (the interpreter alone: "
                     f"{t_py:.2f} s)", t_imp, None, l0, cpu[-1]))
        from ident.cli import _read_logs
        logs = _read_logs(paths)
    res = identify(logs, "ekf", {"identifiability": False})
    free = list(res.free)
    l0 = load()
    t_an = _best(lambda: identifiability.analyse(res.model, logs, free, None, res), repeat, cpu)
    rows.append(("identifiability analysis alone (the three zig-zags, 38 free)", t_an, 0.5, l0, cpu[-1]))
    four = fit_set(dm, noise=NoiseModel(), seed=0)
    r4 = identify(four, "ekf", {"identifiability": False})
    advise_result(r4, four[:1])                   # first calls
    l0 = load()
    t_adv = _best(lambda: advise_result(r4, four), repeat, cpu)
    rows.append(("experiment advice on ident.trials.fit_set's four trials (7 candidates flown and analysed)",
                 t_adv, 3.0, l0, cpu[-1]))
    lines = ["Issue 14's goals (best of %d; load average when each figure was taken, 2 cores; above about 0.3 "
             "other work was running and the wall times are inflated: the CPU time, of this process and its "
             "children, is the figure load does not inflate much)." % repeat, "",
             "| what | wall time [s] | CPU time [s] | goal [s] | load |", "|---|---|---|---|---|"]
    for what, t, goal, ld, c in rows:
        lines.append(f"| {what} | {t:.2f} | {c:.2f} | {'' if goal is None else f'< {goal:g}'} | {ld} |")
    return "\n".join(lines), rows


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if "--issue14" in argv:
        body, _ = issue14(repeat=1 if "--quick" in argv else 3)
        res, nsteps = per_step(seed_model(), standard_set(seed_model())[1], reps=1 if "--quick" in argv else 3)
        ours = res.get("compiled", res["block"])
        body += (f"\n\nEKF step, 15/15 zig-zag, 35 states (u, v, r, psi + 31 coefficients), 4 measurements: "
                 f"{ours[0]:.1f} us (compiled, the default) against filterpy's {res['filterpy'][0]:.1f} us on the "
                 f"same problem: {res['filterpy'][0] / ours[0]:.1f}x (goal: at least 5x); load "
                 f"{os.getloadavg()[0]:.2f}.")
        print(body)
        if "--quick" not in argv:
            from bench._record import record
            record("ident-issue14", body, "python -m bench.bench_ident --issue14")
        return 0
    if "--checks" in argv:
        body = checks()
        from bench._record import record
        record("ident-ekf-checks", body, "python bench/bench_ident.py --checks")
        return 0
    quick = "--quick" in argv
    truth = seed_model()
    logs = standard_set(truth)
    samples = sum(len(lg.t) for lg in logs)
    lines = [f"Standard set: 5/5, 15/15, 25/25 zig-zags, 10 Hz, default noise, {samples} samples, "
             f"model structure {truth.structure} ({len(truth.theta)} coefficients); "
             "initial guess +20 %, every non-zero coefficient free, identifiability analysis off. "
             f"Load average {os.getloadavg()[0]:.2f} at the start (2 cores; above about 0.3 other work "
             "was running and the figures are noisy); per-step figures: best of interleaved repeats.  "
             "The error column is over all 30 free coefficients, "
             "many of them confounded in calm zig-zags (see ident.identifiability): not an accuracy "
             "claim.", "",
             "| method | time [s] | free | median rel. error |", "|---|---|---|---|"]
    for method, t, nfree, med, _ in time_methods(truth, logs, repeat=1 if quick else 2):
        lines.append(f"| {method} | {t:.2f} | {nfree} | {100 * med:.2f} % |")
        print(f"{method}: {t:.2f} s, median rel. error {100 * med:.2f} %")
    t0 = time.perf_counter()
    identify(logs, "ekf", {}, base_model=perturbed(truth))
    t_ident = time.perf_counter() - t0
    dm = default_model()
    if dm.structure != truth.structure:       # the default model file's own (variant) structure
        dlogs = standard_set(dm)
        t0 = time.perf_counter()
        identify(dlogs, "ekf", {"identifiability": False}, base_model=perturbed(dm))
        t_def = time.perf_counter() - t0
        lines.append(f"\nEKF on the standard set generated with the default model file's structure "
                     f"{dm.structure} ({len(dm.theta)} coefficients): {t_def:.2f} s.")
        print(f"ekf, {dm.structure}: {t_def:.2f} s")
    lines.append(f"\nEKF with the identifiability analysis (ident.identifiability) included: {t_ident:.2f} s.")
    print(f"ekf + identifiability: {t_ident:.2f} s")

    res, nsteps = per_step(truth, logs[1], reps=1 if quick else 5)
    ours = res.get("compiled", res["block"])          # the default: compiled where numba is installed
    blk, dense, fpy = res["block"], res["dense"], res["filterpy"]
    rel = lambda a, b: float(np.max(np.abs(a - b)) / max(1e-300, np.max(np.abs(a))))  # noqa: E731
    dz, dP = rel(ours[1], fpy[1]), rel(ours[2], fpy[2])
    dzd, dzc = rel(blk[1], dense[1]), rel(blk[1], ours[1])
    generic = filterpy_generic()
    cov = covariance_prediction_only()
    rows = []
    if "compiled" in res:
        rows.append(f"| ident.ekf, compiled step (ident.ekf_kernel, numba {ekf_kernel.numba.__version__}; the default) | "
                    f"{ours[0]:.1f} |")
    else:
        rows.append("| ident.ekf, compiled step | numba not installed |")
    lines += ["", f"Per step, 15/15 zig-zag ({nsteps} steps), {ours[3]} states, 4 measurements (u, v, r, psi), "
              "whole step (linearisation, RK4, covariance, update):", "",
              "| filter | us / step |", "|---|---|", *rows,
              f"| ident.ekf, numpy, block-wise covariance | {blk[0]:.1f} |",
              f"| ident.ekf, numpy, dense covariance | {dense[0]:.1f} |",
              f"| filterpy ExtendedKalmanFilter, same propagation and Jacobians | {fpy[0]:.1f} |",
              f"| filterpy generic predict + update alone (no model) | {generic:.1f} |", "",
              f"Speed-up of the default filter over filterpy: {fpy[0] / ours[0]:.2f}x (numpy block-wise: "
              f"{fpy[0] / blk[0]:.2f}x).  Agreement with filterpy: coefficients {dz:.1e}, covariance {dP:.1e} "
              f"(max relative difference); numpy block vs dense: {dzd:.1e}; compiled vs numpy: {dzc:.1e}.",
              "", f"Covariance prediction alone (35 states, numpy): block-wise {cov['block']:.2f} us, dense "
              f"{cov['dense']:.2f} us ({cov['dense'] / cov['block']:.1f}x)."]
    body = "\n".join(lines)
    print(body)
    if not quick:
        from bench._record import record
        record("ident-speed", body, "python bench/bench_ident.py")
    ok = dz < 1e-9 and dP < 1e-9
    if not ok:
        print("WARNING: filterpy and ident.ekf disagree beyond 1e-9", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
