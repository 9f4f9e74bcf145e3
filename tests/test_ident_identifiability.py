"""ident.identifiability: structural confounding and information of the standard trials."""
import math

import numpy as np
import pytest

from ident.identifiability import IdentifiabilityError, analyse, simulate_log
from ident.trials import fit_set, reference_model, zigzag_set

FAST = {"stride": 2, "max_step_s": 0.2}


@pytest.fixture(scope="module")
def model():
    return reference_model()


@pytest.fixture(scope="module")
def calm(model):
    return analyse(model, zigzag_set(model), **FAST)


@pytest.fixture(scope="module")
def windy(model):
    return analyse(model, fit_set(model), **FAST)


def _combo(a, *members):
    g = a.group_of(members[0])
    assert g is not None, f"{members[0]} is in no confounded group"
    assert sorted(g["members"]) == sorted(members)
    assert len(g["combinations"]) == 1
    return g["combinations"][0]


def test_calm_water_aero_hydro_twin_is_a_combination(calm):
    assert calm.status["X_Au"] == "combination" and calm.status["X_Hu"] == "combination"
    c = _combo(calm, "X_Au", "X_Hu")
    assert c["weights"]["X_Au"] == pytest.approx(1.0, abs=1e-3)
    assert c["weights"]["X_Hu"] == pytest.approx(1.0, abs=1e-3)
    assert c["informed"] and c["posterior_over_prior"] < 0.2
    assert c["estimate"] == pytest.approx(calm.theta[calm.names.index("X_Au")] + calm.theta[calm.names.index("X_Hu")])
    assert calm.value("X_Au") is None and calm.value("X_Hu") is None
    # the aerodynamic twin does not move (about 1), the hydrodynamic one absorbs the correction
    assert calm.ratio[calm.names.index("X_Au")] > 0.95
    assert calm.ratio[calm.names.index("X_Hu")] < 0.1


def test_N_Ar_N_Hr_confounded_even_in_wind(calm, windy):
    for a in (calm, windy):
        c = _combo(a, "N_Ar", "N_Hr")
        assert c["expression"] == "N_Ar + N_Hr"
        assert a.status["N_Ar"] == "combination"
        # equal priors: only the sum moves, each std falls to 1/sqrt(2) of its prior
        assert a.ratio[a.names.index("N_Ar")] == pytest.approx(1 / math.sqrt(2), abs=0.01)
        assert "identical regressors" in a.group_of("N_Ar")["note"]


def test_turning_circle_in_wind_separates_the_X_and_Y_twins(calm, windy):
    xy = [n for n in calm.names if n[0] in "XY"]
    assert all(calm.group_of(n) is not None for n in xy)
    assert all(windy.group_of(n) is None for n in xy)
    assert windy.status["X_Au"] == "identified" and windy.status["Y_Av"] == "identified"


def test_well_excited_coefficient_is_identified(calm, windy):
    for a in (calm, windy):
        assert a.status["C_R4"] == "identified"
        est, std = a.value("C_R4")
        assert std < 0.01 * abs(est)


def test_unexcited_coefficients_are_not_identified(calm, windy):
    # the v r^2 and v^2 r yaw terms: not informed by these trials
    for a in (calm, windy):
        for n in ("N_Hvvr", "N_Avrr", "N_Hvrr"):
            assert a.status[n] == "not identified", (n, a.status[n])
            assert a.value(n) is None
    assert windy.ratio[windy.names.index("N_Hvvr")] > 0.95


def test_coefficient_with_no_sensitivity_is_not_identified(model):
    # C_R2 multiplies |delta| * Pd: a straight run (rudder at zero) carries no information on it
    from sim.manoeuvres import straight_run
    from sim.triallog import TrialLog
    log = TrialLog.from_trajectory(straight_run(model, speed_kn=10, pitch=0.8, duration_s=60.0))
    a = analyse(model, [log], free=["C_R2", "X_Hu"], **FAST)
    assert a.status["C_R2"] == "not identified"
    assert a.ratio[0] == pytest.approx(1.0, abs=1e-6)


def test_batched_resimulation_matches_scalar(model):
    log = zigzag_set(model)[1]
    t, xs = simulate_log(model, log, np.repeat(model.theta[:, None], 2, axis=1), max_step_s=0.1)
    t1, x1 = simulate_log(model, log, max_step_s=0.1)
    assert np.max(np.abs(xs[:, :, 0] - x1[:, :, 0])) < 1e-8
    # and follows the simulator's own run closely (controls interpolated between samples)
    assert np.max(np.abs(np.degrees(x1[:, 2, 0] - log.psi))) < 0.1


def test_bad_input_is_a_clear_error(model):
    logs = zigzag_set(model)[:1]
    with pytest.raises(IdentifiabilityError, match="positive"):
        analyse(model, logs, free=["X_Hu"], prior_std=[-1.0])
    with pytest.raises(IdentifiabilityError, match="unknown"):
        analyse(model, logs, free=["X_Nope"])
    with pytest.raises(IdentifiabilityError, match="no trials"):
        analyse(model, [], free=["X_Hu"])


def test_advice_finds_the_trial_that_separates_the_calm_water_twins(model):
    from ident.advice import advise
    from ident.trials import STEADY_WIND, turning_trial, zigzag_trial
    calm = [zigzag_trial(model, 15.0, duration_s=100.0)]
    cands = [("turning circle in wind", turning_trial(model, 25.0, wind=STEADY_WIND, duration_s=150.0)),
             ("turning circle calm", turning_trial(model, 25.0, duration_s=150.0))]
    adv = advise(model, calm, candidates=cands)
    assert [c["name"] for c in adv["candidates"]][0] == "turning circle in wind"
    demo = {r["name"]: r for r in adv["demonstration"]["rows"]}
    assert demo["X_Au"]["before"] == "combination" and demo["X_Au"]["after"] == "identified"
    calm_row = next(c for c in adv["candidates"] if c["name"] == "turning circle calm")
    assert adv["candidates"][0]["improved"] > calm_row["improved"]


def test_marginal_block_is_the_schur_complement():
    from ident.identifiability import marginal_block
    rng = np.random.default_rng(3)
    Sz, S0 = rng.normal(size=(200, 5)), rng.normal(size=(200, 6))
    f = 10.0
    B = marginal_block(Sz, S0, f)
    schur = Sz.T @ Sz - Sz.T @ S0 @ np.linalg.solve(S0.T @ S0 + np.eye(6) / f ** 2, S0.T @ Sz)
    assert B.shape == (5, 5)
    np.testing.assert_allclose(B.T @ B, schur, rtol=1e-10, atol=1e-10)
    assert np.all(np.linalg.eigvalsh(Sz.T @ Sz - B.T @ B) > 0)     # the nuisance costs information


def test_posterior_std_is_what_output_error_reports():
    """The analysis marginalises each trial's unknown initial state as the estimators do: on a
    noisy 240 s identification input its posterior std equals output error's own std, while
    taking the first sample as the exact initial state understates X_Huu's std by about 10%."""
    import ident
    from ident.trials import add_noise, identification_input_trial
    from sim.noise import NoiseModel
    truth = reference_model()
    logs = add_noise([identification_input_trial(truth)], NoiseModel(), 7)
    free = ["X_Au", "X_Hu", "X_Huu", "C_R1"]
    res = ident.identify(logs, method="oe", options={"free": free}, base_model=truth)
    names = list(res.names)
    oe_std = np.array([res.std[names.index(n)] for n in free])
    A = res.identifiability
    assert A["initial_state"] == "estimated"
    est = np.array([A["posterior_std"][A["names"].index(n)] for n in free])
    np.testing.assert_allclose(est, oe_std, rtol=0.03)
    known = analyse(truth, logs, free, res.prior_std[[names.index(n) for n in free]], initial_state="known",
                     residual_noise=False)
    k = free.index("X_Huu")
    assert known.posterior_std[k] < 0.95 * oe_std[k]
    with pytest.raises(IdentifiabilityError, match="initial_state"):
        analyse(truth, logs, free, initial_state="first sample")


def test_residual_level_replaces_the_noise_where_the_model_misses():
    """With the true model the re-simulation residuals are at the noise level (about 1 per
    channel, nothing changed); with a wrong model they are far above it, the analysis says so
    and takes the residual level as the noise, so it claims less information."""
    from ident.identifiability import RESIDUAL_MARGIN
    from ident.trials import add_noise, zigzag_trial
    from sim.noise import NoiseModel
    truth = reference_model()
    logs = add_noise([zigzag_trial(truth, 15.0)], NoiseModel(), 11)
    free = ["Y_Hv", "N_Hv", "C_R4"]
    good = analyse(truth, logs, free, **FAST)
    (lv,) = good.residual_levels
    assert set(lv) == {"x", "y", "psi", "u", "v", "r"}
    assert all(0.8 < v < 1.2 for v in lv.values()), lv
    assert not any("misses" in n for n in good.notes)
    wrong = truth.with_coefficients(np.where(np.array(truth.coefficient_names) == "N_Hv", 0.7, 1.0) * truth.theta)
    bad = analyse(wrong, logs, free, **FAST)
    worst = max(bad.residual_levels[0].values())
    assert worst > RESIDUAL_MARGIN
    assert any("misses" in n for n in bad.notes)
    off = analyse(wrong, logs, free, residual_noise=False, **FAST)
    assert off.residual_levels is None
    assert np.all(bad.posterior_std > off.posterior_std * 1.2)
