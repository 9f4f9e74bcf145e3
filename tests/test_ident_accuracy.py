"""ident.accuracy on small synthetic cases: the design probability of known Gaussians against
closed forms, the prior-free bound of a known Fisher information, calibration and efficiency
statistics of synthetic errors, the binomial interval."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binom, multivariate_normal

from ident import accuracy
from ident.trials import reference_model


def test_closed_form_of_a_diagonal_gaussian():
    sd = np.array([0.01, 0.02, 0.005])
    lim = np.array([0.03, 0.02, 0.01])
    p, se = accuracy.pass_probability(lim, np.diag(sd ** 2))
    expect = math.erf(3 / math.sqrt(2)) * math.erf(1 / math.sqrt(2)) * math.erf(2 / math.sqrt(2))
    assert se == 0.0 and math.isclose(p, expect, rel_tol=1e-12)
    assert math.isclose(p, 0.9973 * 0.6827 * 0.9545, rel_tol=1e-3)      # the 3-, 1-, 2-sigma rules


def test_monte_carlo_against_the_closed_form_and_a_correlated_cdf():
    sd = np.array([0.01, 0.02, 0.005])
    lim = np.array([0.015, 0.03, 0.01])
    exact, _ = accuracy.pass_probability(lim, np.diag(sd ** 2), method="closed")
    p, se = accuracy.pass_probability(lim, np.diag(sd ** 2), samples=200_000, method="mc")
    assert 0 < se < 0.002 and abs(p - exact) < 4 * se
    # correlated 2-D: the rectangle probability by inclusion-exclusion of the bivariate normal cdf
    C = np.array([[1.0, -0.84], [-0.84, 1.0]]) * np.outer([0.0277, 0.05], [0.0277, 0.05])
    lim2 = np.array([0.03, 0.06])
    F = multivariate_normal(mean=[0, 0], cov=C).cdf
    rect = (F(lim2) - F([-lim2[0], lim2[1]]) - F([lim2[0], -lim2[1]]) + F(-lim2))
    p2, se2 = accuracy.pass_probability(lim2, C, samples=200_000)
    assert abs(p2 - rect) < 4 * se2 + 1e-4
    # the correlation matters here: the product of the marginals is below the joint probability
    indep = math.erf(0.03 / 0.0277 / math.sqrt(2)) * math.erf(0.06 / 0.05 / math.sqrt(2))
    assert p2 > indep + 10 * se2


def test_pass_probability_refuses_bad_input():
    with pytest.raises(ValueError, match="positive limits"):
        accuracy.pass_probability([0.0, 1.0], np.eye(2))
    with pytest.raises(ValueError, match="diagonal"):
        accuracy.pass_probability([1.0, 1.0], [[1.0, 0.5], [0.5, 1.0]], method="closed")
    assert accuracy.pass_probability([], np.zeros((0, 0))) == (1.0, 0.0)


def _analysis(F, prior, names, groups=(), status=None):
    """An analysis dict (Identifiability.to_dict's keys) from a Fisher information F in prior units."""
    s2, V = np.linalg.eigh(F)
    order = np.argsort(s2)[::-1]
    s, V = np.sqrt(np.clip(s2[order], 0, None)), V[:, order]
    post_z = (V / (1 + s ** 2)) @ V.T
    cov = prior[:, None] * post_z * prior[None, :]
    sd = np.sqrt(np.diag(cov))
    return {"names": names, "estimate": [1.0] * len(names), "prior_std": prior.tolist(),
            "posterior_std": sd.tolist(), "correlation": (cov / np.outer(sd, sd)).tolist(),
            "singular_values": s.tolist(), "singular_vectors": V.tolist(), "groups": list(groups),
            "status": status or {n: "identified" for n in names}}


def test_prior_free_bound_is_the_inverse_fisher_information():
    prior = np.array([0.5, 2.0, 1.0])
    F = np.array([[400.0, 30.0, 0.0], [30.0, 25.0, 5.0], [0.0, 5.0, 900.0]])    # prior units
    a = _analysis(F, prior, ["a", "b", "c"])
    D = np.diag(prior)
    assert np.allclose(accuracy.prior_free_cov(a), D @ np.linalg.inv(F) @ D, rtol=1e-9)
    assert np.allclose(accuracy.analysis_cov(a), D @ np.linalg.inv(F + np.eye(3)) @ D, rtol=1e-9)


def test_prior_free_bound_leaves_out_a_confounded_difference():
    """b and c are twins (identical sensitivity): F is singular along b - c (prior units); the
    prior-free bound of a and of the combination b + c is finite and equals the one of the
    reduced problem with b + c as one parameter."""
    prior = np.array([1.0, 1.0, 1.0])
    g = np.array([[10.0, 3.0], [3.0, 4.0]])            # information on (a, b + c) in that basis
    T = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])   # (a, b + c) = T z
    F = T.T @ g @ T
    groups = [{"members": ["b", "c"], "unresolved_directions": [{"b": 1.0, "c": -1.0}], "combinations": []}]
    a = _analysis(F, prior, ["a", "b", "c"], groups, {"a": "identified", "b": "combination", "c": "combination"})
    C = accuracy.prior_free_cov(a)
    reduced = np.linalg.inv(g)
    assert math.isclose(C[0, 0], reduced[0, 0], rel_tol=1e-9)
    w = np.array([0.0, 1.0, 1.0])
    assert math.isclose(w @ C @ w, reduced[1, 1], rel_tol=1e-9)


def test_design_on_a_known_gaussian_uses_the_bars_of_the_terms():
    m = reference_model()
    names = ["C_R1", "C_R2", "X_Auv"]                  # linear (3 %), nonlinear (15 %), nonlinear
    theta = np.array([m.coefficients[n] for n in names])
    prior = 0.5 * np.abs(theta)
    rel = np.array([0.02, 0.10, 0.05])                  # posterior std / value, uncorrelated
    F = np.diag((prior / (rel * np.abs(theta))) ** 2 - 1.0)
    a = _analysis(F, prior, names, status={"C_R1": "identified", "C_R2": "identified", "X_Auv": "not identified"})
    a["estimate"] = theta.tolist()
    d = accuracy.design(a, m)
    assert d["identified"] == ["C_R1", "C_R2"] and d["bars"] == {"C_R1": 0.03, "C_R2": 0.15}
    expect = math.erf(1.5 / math.sqrt(2)) * math.erf(1.5 / math.sqrt(2))
    assert math.isclose(d["probability"], expect, rel_tol=1e-9) and d["probability_se"] == 0.0
    assert math.isclose(d["coefficients"]["C_R1"]["std"], 0.02 * abs(theta[0]), rel_tol=1e-9)
    # prior-free: the std of the inverse information alone, a little larger
    pf = d["coefficients"]["C_R1"]["prior_free_std"] / abs(theta[0])
    assert math.isclose(pf, 1.0 / math.sqrt(1.0 / 0.02 ** 2 - 1.0 / 0.5 ** 2), rel_tol=1e-9) and pf > 0.02
    assert d["probability_prior_free"] < d["probability"]
    assert "C_R1" in accuracy.design_text(d) and f"{100 * expect:.1f} %" in accuracy.design_text(d)


def test_calibration_of_synthetic_errors():
    rng = np.random.default_rng(5)
    sd = {"a": 0.02, "b": 0.5}
    good = {q: [(s * rng.standard_normal(), s) for _ in range(300)] for q, s in sd.items()}
    c = accuracy.calibration(good)
    assert c["intervals"] == 600 and abs(c["coverage"] - 0.95) < 0.03 and c["ok"]
    assert all(abs(r - 1.0) < 0.1 for r in c["ratios"].values())
    over = {**good, "b": [(2 * e, s) for e, s in good["b"]]}          # b's errors twice what it reports
    c = accuracy.calibration(over)
    assert not c["ok"] and not c["ratios_ok"]["b"] and c["ratios_ok"]["a"] and 1.8 < c["ratios"]["b"] < 2.2
    few = {"a": good["a"][:100]}                                      # too few intervals for the bar
    assert not accuracy.calibration(few)["coverage_ok"]
    exact = accuracy.calibration({"q": [(1.0, 1.0), (-3.0, 1.0)]})    # one covered of two; rms sqrt(5)
    assert exact["covered"] == 1 and exact["coverage"] == 0.5 and math.isclose(exact["ratios"]["q"], math.sqrt(5))


def test_efficiency_against_the_bound():
    e = accuracy.efficiency({"a": [0.03, -0.03, 0.03, -0.03], "b": [0.1, -0.1]}, {"a": 0.025, "b": 0.1}, 1.25)
    assert math.isclose(e["a"]["ratio"], 1.2) and e["a"]["ok"]
    assert math.isclose(e["b"]["ratio"], 1.0) and e["b"]["ok"]
    e = accuracy.efficiency({"a": [0.04, -0.04]}, {"a": 0.025}, 1.5)
    assert math.isclose(e["a"]["ratio"], 1.6) and not e["a"]["ok"]


def test_seed_bars_chance_against_the_chi_square_law():
    """One coefficient: its ratio over 20 seeds is sqrt(chi2_20 / 20); independent coefficients
    multiply; fully correlated ones are one coefficient."""
    from scipy import stats
    n, lo, hi = 20, 0.75, 1.33
    one = stats.chi2.cdf(hi ** 2 * n, n) - stats.chi2.cdf(lo ** 2 * n, n)
    eff = stats.chi2.cdf(1.25 ** 2 * n, n)
    r = accuracy.seed_bars_chance(np.eye(1), n, 1.25, (lo, hi), samples=40_000, seed=3)
    se = math.sqrt(0.25 / 40_000)
    assert abs(r["calibration_ratios"] - one) < 4 * se and abs(r["efficiency"] - eff) < 4 * se
    r5 = accuracy.seed_bars_chance(np.diag([1.0, 4.0, 9.0, 0.01, 2.0]), n, 1.25, (lo, hi), samples=40_000, seed=4)
    assert abs(r5["calibration_ratios"] - one ** 5) < 4 * se and abs(r5["efficiency"] - eff ** 5) < 4 * se
    same = accuracy.seed_bars_chance(np.ones((5, 5)) + 1e-12 * np.eye(5), n, 1.25, (lo, hi), samples=40_000, seed=5)
    assert abs(same["calibration_ratios"] - one) < 4 * se
    assert accuracy.seed_bars_chance(np.eye(3), n, 1.25)["both"] <= accuracy.seed_bars_chance(np.eye(3), n, 1.25)["efficiency"]


@pytest.mark.parametrize("n,p", [(20, 0.597), (20, 0.95), (20, 0.02), (50, 0.5), (20, 1.0)])
def test_binomial_interval_against_scipy(n, p):
    lo, hi = accuracy.binomial_interval(n, p)
    assert binom.cdf(lo - 1, n, p) <= 0.025 + 1e-12 and binom.cdf(lo, n, p) > 0.025 - 1e-12
    assert binom.sf(hi, n, p) <= 0.025 + 1e-12 and (hi == n or binom.sf(hi - 1, n, p) > 0.025 - 1e-12)
    assert lo <= n * p <= hi


def test_advice_states_the_design_probability_of_the_trials_and_of_each_candidate():
    from ident.advice import advise
    from ident.identifiability import analyse
    from ident.trials import STEADY_WIND, turning_trial, zigzag_trial
    m = reference_model()
    calm = [zigzag_trial(m, 15.0, duration_s=100.0)]
    turn = turning_trial(m, 25.0, wind=STEADY_WIND, duration_s=150.0)
    free = ["X_Hu", "Y_Hv", "N_Hv", "N_Hr", "C_R4", "C_R1", "Y_Av", "N_Av"]
    prior = {n: 0.5 * abs(m.coefficients[n]) for n in free}
    adv = advise(m, calm, free, prior, candidates=[("turn in wind", turn)])
    coarse = {"stride": 2, "max_step_s": 0.2}           # advise's sampling of the sensitivities
    before = accuracy.design(analyse(m, calm, free, prior, **coarse).to_dict(), m)
    after = accuracy.design(analyse(m, calm + [turn], free, prior, **coarse).to_dict(), m, prior_free=False)
    assert adv["design"]["probability"] == before["probability"] and adv["design"]["identified"] == before["identified"]
    assert adv["candidates"][0]["design_probability"] == after["probability"]
    assert accuracy.design_text(before) in adv["summary"]
    assert f"With turn in wind added: {100 * after['probability']:.1f} %." in adv["summary"]
