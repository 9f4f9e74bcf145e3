"""Trial logs from sensors at different rates: a measured channel with empty cells (no sample at
that time).  The reader keeps them as NaN, and every estimator uses only the samples there are:
the EKF updates with the channels measured at each sample, output error and the identifiability
analysis leave the missing rows out, least squares and validation interpolate."""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

import ident
from ident import ekf_kernel
from ident.data import prepare_trial, start_fit
from ident.ekf import AugmentedEKF, FilterSettings, update_subset
from ident.errors import IdentificationError
from ident.identifiability import initial_state_of
from ident.noise import estimate as estimate_noise
from ident.trials import STEADY_WIND, fit_set, reference_model, turning_trial, zigzag_trial
from ident.validate import validate
from sim.noise import NoiseModel
from sim.triallog import (TrialLogError, read_trial_log, trial_log_to_csv, with_channel_rates)
from sim.units import DEG

HEADER = "time_s,x_m,y_m,heading_deg,u_mps,v_mps,r_degps,rudder_deg,pitch_port,pitch_stbd"


@pytest.fixture(scope="module")
def model():
    return reference_model()


def _text(rows):
    return "\n".join(["# manoeuvre: test", HEADER, *rows]) + "\n"


ROWS = ["0,0,0,340,15,0,0.5,0,0.8,0.8",
        "0.1,,,350,15,0,,0,0.8,0.8",
        "0.2,3,0.1,,15,0,0.5,0,0.8,0.8",
        "0.3,,,10,,,0.5,0,0.8,0.8",
        "0.4,6,0.2,20,15,0,0.5,0,0.8,0.8"]


# -- the reader and the writer ------------------------------------------------------------
def test_empty_cells_of_measured_channels_are_missing_samples():
    log = read_trial_log(_text(ROWS), name="mr.csv")
    assert np.array_equal(log.observed("x"), [True, False, True, False, True])
    assert np.array_equal(np.isnan(log.psi), [False, False, True, False, False])
    # the heading is unwrapped over its own samples: 340, 350, (gap), 10, 20 deg is continuous
    np.testing.assert_allclose(log.psi[[0, 1, 3, 4]] / DEG, [340, 350, 370, 380])
    assert not log.complete
    assert log.sample_counts() == {"x": 3, "y": 3, "psi": 4, "u": 4, "v": 4, "r": 4}
    assert any("'x_m' and 'y_m' have a value in 3 of 5 rows" in w for w in log.warnings), log.warnings
    f = log.filled()
    assert f.complete and f.x[1] == pytest.approx(1.5) and f.psi[2] / DEG == pytest.approx(360.0)


def test_gaps_round_trip_as_empty_cells():
    log = read_trial_log(_text(ROWS))
    text = trial_log_to_csv(log)
    assert "0.1,,,350," in text and ",nan" not in text
    back = read_trial_log(text)
    for c in ("x", "y", "psi", "u", "v", "r"):
        np.testing.assert_allclose(getattr(back, c), getattr(log, c), rtol=1e-6, equal_nan=True)


@pytest.mark.parametrize("row,line,column,words", [
    ("0.2,3,,5,15,0,0.5,0,0.8,0.8", 5, "y_m", ["sampled together", "'x_m' has a value"]),
    ("0.2,3,0.1,5,,0,0.5,0,0.8,0.8", 5, "u_mps", ["sampled together"]),
    ("0.2,3,0.1,5,15,0,0.5,,0.8,0.8", 5, "rudder_deg", ["empty cell", "only measured channels may be empty",
                                                       "controls and wind need a value in every row"]),
    ("0.2,3,0.1,5,15,0,nan,0,0.8,0.8", 5, "r_degps", ["nan is not a finite number"]),   # written out: an error
])
def test_bad_gaps_name_line_and_column(row, line, column, words):
    rows = list(ROWS)
    rows[2] = row
    with pytest.raises(TrialLogError) as ei:
        read_trial_log(_text(rows), name="mr.csv")
    e = ei.value
    assert (e.row, e.column) == (line, column), str(e)
    for w in words:
        assert w in str(e), str(e)


def test_a_column_with_fewer_than_two_values_is_refused():
    rows = [r.split(",") for r in ROWS]
    for r in rows[1:]:
        r[6] = ""
    with pytest.raises(TrialLogError, match="only 1 of 5 rows have a value") as ei:
        read_trial_log(_text([",".join(r) for r in rows]))
    assert ei.value.column == "r_degps" and ei.value.row == 2


def test_latlon_origin_is_the_first_fix_when_the_first_row_has_none():
    text = "\n".join(["time_s,lat_deg,lon_deg,heading_deg,rudder_deg,pitch_port,pitch_stbd",
                      "0,,,0,0,0.8,0.8", "1,50,1,0,0,0.8,0.8", "2,,,0,0,0.8,0.8",
                      "3,50.001,1,0,0,0.8,0.8"]) + "\n"
    log = read_trial_log(text)
    assert log.meta["origin_lat_deg"] == "50"
    assert log.x[1] == 0.0 and log.x[3] == pytest.approx(111.2, abs=0.1) and math.isnan(log.x[0])


def test_with_channel_rates_keeps_one_sample_per_interval(model):
    log = zigzag_trial(model, 15.0)                       # 10 Hz
    thin = with_channel_rates(log, {"x": 1.0, "u": 2.5})
    n = len(log.t)
    assert thin.sample_counts()["x"] == thin.sample_counts()["y"] == math.ceil((log.t[-1] - log.t[0]) * 1.0 + 1e-9)
    assert abs(thin.sample_counts()["u"] - 2.5 * (log.t[-1] - log.t[0])) <= 1
    assert thin.sample_counts()["psi"] == n and np.array_equal(thin.observed("u"), thin.observed("v"))
    with pytest.raises(ValueError, match="unknown channel"):
        with_channel_rates(log, {"q": 1.0})


# -- the EKF update with the channels there are ----------------------------------------------
def _joseph(P, x, zk, idx, rdiag, ipsi):
    """The textbook update on the channels with a sample (C selects them; R diagonal)."""
    sel = [a for a in range(len(zk)) if np.isfinite(zk[a])]
    n = P.shape[0]
    C = np.zeros((len(sel), n))
    for row, a in enumerate(sel):
        C[row, idx[a]] = 1.0
    R = np.diag([rdiag[a] for a in sel])
    y = np.array([zk[a] - x[idx[a]] for a in sel])
    for row, a in enumerate(sel):
        if a == ipsi:
            y[row] = (y[row] + math.pi) % (2 * math.pi) - math.pi
    S = C @ P @ C.T + R
    K = P @ C.T @ np.linalg.inv(S)
    IKC = np.eye(n) - K @ C
    return x + K @ y, IKC @ P @ IKC.T + K @ R @ K.T, float(y @ np.linalg.solve(S, y)), len(sel)


@pytest.mark.parametrize("zk", [[15.2, np.nan, 0.01, 6.2], [np.nan, np.nan, np.nan, 0.3],
                                [np.nan] * 4, [15.2, 0.1, 0.01, 6.2]])
def test_update_subset_is_the_textbook_update(zk):
    g = np.random.default_rng(1)
    nd, nf = 4, 3
    n = nd + nf
    A = g.normal(size=(n, n))
    P0 = A @ A.T + n * np.eye(n)
    x0 = np.concatenate([[15.0, 0.2, 0.0, -0.05], g.normal(size=nf)])
    idx, rdiag, ipsi = np.arange(4), np.array([0.05, 0.05, 0.002, 0.004]) ** 2, 3
    zk = np.array(zk, dtype=float)
    xe, Pe, ne, me = _joseph(P0, x0, zk, idx, rdiag, ipsi)
    P, s, z = P0.copy(), list(x0[:nd]), x0[nd:].copy()
    cs, cc = np.zeros(4), np.zeros(4, dtype=np.int64)
    nis, mk = update_subset(P, s, z, zk, idx, rdiag, ipsi, cs, cc)
    assert mk == me
    ok = np.isfinite(zk)                          # innovation levels: y_a^2 / S_aa of the channels used
    S_diag = np.diag(P0)[:4] + rdiag
    y = zk - x0[:4]
    y[3] = (y[3] + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(cs, np.where(ok, y * y / S_diag, 0.0), rtol=1e-12, atol=0)
    assert np.array_equal(cc, ok.astype(int))
    np.testing.assert_allclose(np.concatenate([s, z]), xe, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(P, Pe, rtol=1e-10, atol=1e-12)
    assert nis == pytest.approx(ne, rel=1e-10, abs=1e-14)
    if ekf_kernel.AVAILABLE:            # the compiled update: the same numbers
        P2, xa, z2, th = P0.copy(), np.concatenate([x0[:nd], [0.0, 0.0]]), x0[nd:].copy(), np.zeros(nf)
        m = 4
        cs2, cc2 = np.zeros(m), np.zeros(m, dtype=np.int64)
        e, info, mk2 = ekf_kernel.update(P2, xa, zk, ipsi, idx.astype(np.int64), rdiag,
                                         np.empty((n, m)), np.empty((m, m)), np.empty((m, n)), np.empty((m, n)),
                                         np.empty(n), z2, th, np.zeros(nf), np.ones(nf), np.arange(nf), cs2, cc2)
        assert info == 0 and mk2 == me
        np.testing.assert_allclose(cs2, cs, rtol=1e-12, atol=0)
        assert np.array_equal(cc2, cc)
        np.testing.assert_allclose(np.concatenate([xa[:nd], z2]), xe, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(P2, Pe, rtol=1e-10, atol=1e-12)
        assert e == pytest.approx(ne, rel=1e-10, abs=1e-14)


@pytest.mark.skipif(not ekf_kernel.AVAILABLE, reason="numba not installed")
def test_compiled_and_numpy_filters_agree_on_a_log_with_gaps(model):
    log = with_channel_rates(NoiseModel(seed=2).apply(zigzag_trial(model, 15.0)), {"x": 1.0, "u": 2.0, "r": 5.0})
    trial = prepare_trial(log)
    names = list(model.coefficient_names)
    free = np.array([names.index(n) for n in ("Y_Hv", "N_Hr", "C_R1", "N_Hv")])
    out = []
    for kernel in ("numpy", "numba"):
        base = model.theta.copy()
        base[free] *= 1.2
        ekf = AugmentedEKF(model, free, base, 0.5 * np.abs(base[free]), FilterSettings(kernel=kernel))
        run = ekf.run_trial(trial)
        out.append((ekf.z.copy(), ekf.Pzz.copy(), run.nis, run.dof))
    np.testing.assert_allclose(out[1][0], out[0][0], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(out[1][1], out[0][1], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(out[1][2], out[0][2], rtol=1e-6, atol=1e-9)
    assert np.array_equal(out[0][3], out[1][3])
    # psi alone; psi and r (5 Hz); psi, u, v (2 Hz, off the r grid); all six (every second)
    assert set(np.unique(out[0][3]).tolist()) == {1, 2, 3, 6}


def test_prepare_trial_checks_gaps(model):
    log = zigzag_trial(model, 15.0)
    u = log.u.copy()
    u[5] = np.nan
    with pytest.raises(IdentificationError, match="'u' and 'v' must be sampled together"):
        prepare_trial(log.copy(u=u))
    r = np.full(len(log.t), np.nan)
    r[3] = 0.0
    with pytest.raises(IdentificationError, match="channel 'r' has 1 samples"):
        prepare_trial(log.copy(r=r))
    rud = log.rudder.copy()
    rud[7] = np.nan
    with pytest.raises(IdentificationError, match="input 'rudder' is not a finite number"):
        prepare_trial(log.copy(rudder=rud))


def test_start_fit_uses_only_the_samples():
    t = np.arange(0, 5, 0.1)
    a = np.where(np.arange(len(t)) % 10 == 3, 2.0 + 0.5 * t, np.nan)     # 1 Hz, none at t = 0
    value, slope = start_fit(t, a, 1.0)
    assert value == pytest.approx(2.0) and slope == pytest.approx(0.5)
    assert start_fit(t, np.full(len(t), np.nan), 1.0) is None


# -- identification and validation on multi-rate logs ------------------------------------------
@pytest.fixture(scope="module")
def logs(model):
    full = fit_set(model, NoiseModel(), seed=4)
    return full, [with_channel_rates(lg, {"x": 1.0, "u": 2.0}) for lg in full]


def test_ekf_identifies_from_multirate_logs_and_the_analysis_counts_only_the_samples(model, logs):
    full, thin = logs
    rf = ident.identify(full, method="ekf", base_model=model)
    rt = ident.identify(thin, method="ekf", base_model=model)
    names = list(rt.names)
    st = rt.identifiability["status"]
    assert sum(v == "identified" for v in st.values()) >= 18
    for n in rt.free:
        if st[n] == "identified":
            i = names.index(n)
            assert abs(rt.theta[i] - model.coefficients[n]) < 4.5 * rt.std[i], n
    # fewer samples of u, v, x, y: less information; the rows of the missing samples are not counted
    pf = np.array(rf.identifiability["posterior_std"])
    pt = np.array(rt.identifiability["posterior_std"])
    assert np.all(pt >= pf * (1 - 1e-6))
    i = rt.identifiability["names"].index("X_Hu")      # a surge term: informed by u and the positions
    assert pt[i] > 1.2 * pf[i]
    tr = rt.trials[0]
    assert tr["channel_samples"]["x"] < tr["samples"] / 5 and tr["channel_samples"]["psi"] == tr["samples"]
    assert all(math.isfinite(t["nis_mean"]) for t in rt.history[-1]["trials"])
    exp = rt.history[-1]["trials"][0]["nis_expected"]
    assert 2.0 < exp < 3.0                              # psi, r always; u, v at 2 Hz; x, y at 1 Hz


def test_output_error_counts_only_the_samples(model, logs):
    _, thin = logs
    res = ident.identify(thin[:2], method="oe", base_model=model, options={"oe_max_nfev": 4, "identifiability": False})
    s2 = res.extra["oe"]["s2"]
    assert 0.7 < s2 < 1.4, res.extra["oe"]     # missing rows counted as data would pull it down


def test_noise_estimate_of_a_channel_at_its_own_rate(model, logs):
    _, thin = logs
    data = [prepare_trial(lg, k) for k, lg in enumerate(thin)]
    from ident.ekf import DEFAULT_MEAS_STD
    std, _ = estimate_noise(data, DEFAULT_MEAS_STD)
    assert std["x"] == pytest.approx(0.5, rel=0.2) and std["u"] == pytest.approx(0.05, rel=0.2)


def test_validation_and_initial_state_of_a_multirate_log(model):
    log = with_channel_rates(NoiseModel(seed=5).apply(turning_trial(model, 20.0)), {"x": 1.0, "u": 1.0})
    u = log.u.copy()
    u[0] = np.nan                                       # first velocity sample 1 s in
    log = log.copy(u=u, v=np.where(np.isnan(u), np.nan, log.v))
    x0 = initial_state_of(log)
    assert np.all(np.isfinite(x0)) and abs(x0[3] - 30 * 0.514444) < 0.3
    v = validate(model, [log])
    tr = v["trials"][0]
    assert "interpolated" in tr["gaps"]
    assert tr["open_loop"]["heading_rms_deg"] < 1.0 and math.isfinite(tr["open_loop"]["track_rms_m"])
    assert tr["metrics"]["compare"]["tactical_diameter_m"]["relative"] == pytest.approx(0.0, abs=0.02)


def test_acv_sim_writes_and_acv_ident_fits_a_multirate_log(tmp_path):
    out = tmp_path / "z.csv"
    r = subprocess.run([sys.executable, "-m", "sim.cli", "zigzag", "15", "--model", "mmg", "--duration-s", "60",
                        "--channel-hz", "x=1,u=2", "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    log = read_trial_log(out)
    assert log.meta["channel_hz"] == "x=1,u=2" and log.sample_counts()["x"] == 61
    r = subprocess.run([sys.executable, "-m", "ident.cli", "fit", str(out), "--method", "ls", "--out",
                        str(tmp_path / "m.json"), "--report", str(tmp_path / "r.md")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "r.md").read_text()
    assert "x (61 samples, about 1 Hz)" in md
    bad = subprocess.run([sys.executable, "-m", "sim.cli", "zigzag", "15", "--channel-hz", "x=0"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "positive number of Hz" in bad.stderr


def test_advice_judges_the_candidates_with_the_given_trials_sensors(model):
    from ident.advice import advise, sensors_of, with_sensors
    from ident.trials import zigzag_set
    given = [with_channel_rates(lg.copy(u=None, v=None), {"x": 1.0}) for lg in zigzag_set(model)]
    sens = sensors_of(given)
    assert sens["absent"] == ["u"] and sens["hz"] == {"x": pytest.approx(1.0)}
    cand = with_sensors(turning_trial(model, 25.0, wind=STEADY_WIND), sens)
    assert cand.u is None and cand.v is None and cand.r is not None
    assert cand.sample_counts()["x"] == pytest.approx((cand.t[-1] - cand.t[0]) + 1, abs=1)
    a = advise(model, given, candidates=None)
    assert "as logged with the sensors of the given trials (no velocities (u, v); positions (x, y) at 1 Hz)" \
        in a["summary"], a["summary"]
    full = advise(model, zigzag_set(model))             # every channel at 10 Hz: nothing to say about sensors
    assert "sensors of the given trials" not in full["summary"]
    # what a candidate informs is computed from the samples those sensors would give
    from ident.identifiability import sensitivity_blocks
    free = ["Y_Hv", "N_Hv", "X_Hu", "C_R1"]
    raw = turning_trial(model, 25.0, wind=STEADY_WIND)
    b_raw, b_thin = (sensitivity_blocks(model, [lg], free, None, stride=2, max_step_s=0.2)[0] for lg in (raw, cand))
    assert np.linalg.norm(b_thin) < 0.9 * np.linalg.norm(b_raw)
