"""The accuracy bars of an identification, as statistics (issue 14, "The noisy accuracy bar, restated").

Three bars replace "every coefficient within its bar in every noise seed" (which an efficient
estimator cannot meet: its errors are Gaussian, so some seeds miss):

1. Calibration: the reported intervals say how far off the estimates are -- pooled coverage of
   the 95 % intervals (``calibration``), and per identified coefficient or informed combination
   rms(error) / mean(reported std).
2. Efficiency: the rms error over noise seeds against the Cramer-Rao bound of the trials: the
   prior-free bound (``prior_free_cov``) and the bound with the prior the estimators use (the
   analysis' posterior covariance), see ``efficiency``.
3. Design: 3 % (linear coefficients) / 15 % (nonlinear ones) stays the target of trial design,
   stated as the probability that an efficient estimator meets it (``design``): the chance that
   an error e ~ N(0, C) -- C the analysis' covariance of the identified coefficients -- has
   |e_i| <= bar_i |theta_i| for every identified coefficient i at once.

All functions are pure and work on the analysis as ``ident.identifiability.Identifiability
.to_dict()`` gives it (names, estimate, prior_std, posterior_std, correlation, status, groups,
singular_values, singular_vectors).

The prior-free bound.  The analysis' Fisher information in prior units is F = V diag(s^2) V^T
(s, V: the singular values and right singular vectors of the whitened, prior-scaled sensitivity
with each trial's initial state marginalised: unknown initial states).  Without the prior F is
singular along the structurally unresolved directions of the confounded groups (e.g. the
difference of an aerodynamic and a hydrodynamic twin): those directions are projected out and
the bound is the pseudo-inverse of the rest, C_pf = D (Q F Q)^+ D (D = diag(prior_std), Q the
projector onto the complement of the unresolved directions, in prior units).  It bounds every
identified coefficient (no component along an unresolved direction) and every combination of a
group (orthogonal to them by construction); a weakly informed coefficient that is not identified
gets its own large bound, and is held to no bar.

The design probability is computed by Monte-Carlo: ``samples`` draws (default 20,000, a fixed
seed, so the figure is reproducible; standard error sqrt(p (1 - p) / samples), at most 0.35 %)
of the Gaussian with covariance C scaled by the bars; where C is diagonal (or one coefficient) by
the closed form prod_i erf(bar_i |theta_i| / (sqrt(2) sigma_i)).
"""
from __future__ import annotations

import math

import numpy as np

LINEAR_BAR = 0.03        # relative bar of a linear coefficient (degree <= 1 in the motion, no |.|)
NONLINEAR_BAR = 0.15     # and of every other coefficient
SAMPLES = 20_000
COVERAGE_RANGE = (0.90, 0.99)       # pooled 95 % coverage: calibration bar
MIN_INTERVALS = 400                 # intervals the pooled coverage needs
RATIO_RANGE = (0.75, 1.33)          # rms(error) / mean(reported std): calibration bar
EFFICIENCY_BAR = {"oe": 1.25, "ekf": 1.5}    # rms error / prior-free bound, per method
DESIGN_TARGET = 0.95                # design probability a trial set should reach


def is_linear(term) -> bool:
    """A term of degree at most one in the motion variables (u, v, r, beta, delta and the
    air-relative ua, va), with no absolute value; Pd (known dynamic pressure) counts 0."""
    degree = 0
    for f, p in term.factors:
        if f in ("av", "ava", "adelta"):
            return False
        if f != "Pd":
            degree += p
    return degree <= 1


def bars(model, names) -> dict:
    """{name: relative bar} for the named coefficients of ``model`` (an MMGModel): LINEAR_BAR for
    the linear terms (``is_linear``), NONLINEAR_BAR for the others."""
    terms = {t.name: t for t in model.terms}
    return {n: LINEAR_BAR if is_linear(terms[n]) else NONLINEAR_BAR for n in names}


def analysis_cov(a: dict) -> np.ndarray:
    """The analysis' posterior covariance (with its prior), SI, over a["names"]: correlation
    times the outer product of the posterior std."""
    s = np.asarray(a["posterior_std"], dtype=float)
    return np.asarray(a["correlation"], dtype=float) * np.outer(s, s)


def unresolved_directions(a: dict) -> np.ndarray:
    """(n, k) orthonormal basis, in prior units, of the confounded groups' unresolved directions."""
    names = list(a["names"])
    p = np.asarray(a["prior_std"], dtype=float)
    cols = []
    for g in a.get("groups", []):
        for d in g.get("unresolved_directions", []):
            v = np.zeros(len(names))
            for n, w in d.items():
                v[names.index(n)] = w
            cols.append(v / p)                  # theta coordinates -> prior units
    if not cols:
        return np.zeros((len(names), 0))
    q, r = np.linalg.qr(np.column_stack(cols))
    return q[:, np.abs(np.diag(r)) > 1e-12 * np.abs(r).max()]


def prior_free_cov(a: dict, rcond: float = 1e-13) -> np.ndarray:
    """The prior-free Cramer-Rao bound (SI covariance over a["names"]): D (Q F Q)^+ D (module
    docstring), F from the analysis' singular values and vectors, Q projecting out the confounded
    groups' unresolved directions."""
    s = np.asarray(a["singular_values"], dtype=float)
    V = np.asarray(a["singular_vectors"], dtype=float)
    p = np.asarray(a["prior_std"], dtype=float)
    F = (V * s ** 2) @ V.T
    N = unresolved_directions(a)
    Q = np.eye(len(p)) - N @ N.T
    G = Q @ F @ Q
    w, U = np.linalg.eigh(0.5 * (G + G.T))
    keep = w > rcond * max(w.max(), 0.0)
    Cz = (U[:, keep] / w[keep]) @ U[:, keep].T
    return p[:, None] * Cz * p[None, :]


def pass_probability(limits, cov, samples: int = SAMPLES, seed: int = 0, method: str = "auto") -> tuple:
    """(P(|e_i| <= limits_i for every i), its standard error) for e ~ N(0, cov).  method "closed"
    (cov diagonal: prod erf(limit / (sqrt 2 sigma))), "mc" (Monte-Carlo, ``samples`` draws, seed
    ``seed``) or "auto" (closed where cov is diagonal, else Monte-Carlo)."""
    lim = np.asarray(limits, dtype=float)
    C = np.asarray(cov, dtype=float)
    if lim.size == 0:
        return 1.0, 0.0
    if np.any(lim <= 0) or C.shape != (lim.size, lim.size):
        raise ValueError(f"need positive limits and a ({lim.size}, {lim.size}) covariance, got {C.shape}")
    sd = np.sqrt(np.clip(np.diag(C), 0.0, None))
    diagonal = np.count_nonzero(C - np.diag(np.diag(C))) == 0
    if method == "closed" or (method == "auto" and diagonal):
        if not diagonal:
            raise ValueError("the closed form needs a diagonal covariance")
        with np.errstate(divide="ignore"):
            z = np.where(sd > 0, lim / (math.sqrt(2.0) * np.where(sd > 0, sd, 1.0)), np.inf)
        return float(np.prod([math.erf(x) for x in z])), 0.0
    if method not in ("auto", "mc"):
        raise ValueError(f"method must be 'auto', 'closed' or 'mc', got {method!r}")
    Cs = C / np.outer(lim, lim)                  # the bars scaled to 1
    w, U = np.linalg.eigh(0.5 * (Cs + Cs.T))
    L = U * np.sqrt(np.clip(w, 0.0, None))
    rng = np.random.default_rng(seed)
    hits, done, chunk = 0, 0, 20_000
    while done < samples:
        m = min(chunk, samples - done)
        e = rng.standard_normal((m, lim.size)) @ L.T
        hits += int(np.count_nonzero(np.max(np.abs(e), axis=1) <= 1.0))
        done += m
    p = hits / samples
    return p, math.sqrt(max(p * (1.0 - p), 0.0) / samples)


def design(a: dict, model, samples: int = SAMPLES, seed: int = 0, scale: dict | None = None,
           prior_free: bool = True) -> dict:
    """The design probability of the trials the analysis ``a`` describes: the chance that an
    efficient estimator meets every bar (``bars``) on the coefficients the analysis calls
    identified, with the prior the analysis has (the estimators use it) and prior-free.
    scale: {name: value} the bars are relative to (default the analysis' estimate); prior_free:
    also the prior-free figures (else they are None).
    JSON-able: {"identified", "bars", "probability", "probability_se", "probability_prior_free",
    "probability_prior_free_se", "coefficients": {name: {"bar", "value", "std", "prior_free_std",
    "p", "p_prior_free"}}, "target", "method"}."""
    names = list(a["names"])
    ident = [n for n in names if a["status"].get(n) == "identified"]
    k = [names.index(n) for n in ident]
    b = bars(model, ident)
    theta = np.asarray(a["estimate"], dtype=float)
    value = np.array([float(scale[n]) if scale and n in scale else float(theta[i]) for n, i in zip(ident, k)])
    lim = np.array([b[n] for n in ident]) * np.abs(value)
    C = analysis_cov(a)[np.ix_(k, k)]
    p, se = pass_probability(lim, C, samples, seed)
    Cpf, ppf, sepf = None, None, None
    if prior_free:
        Cpf = prior_free_cov(a)[np.ix_(k, k)]
        ppf, sepf = pass_probability(lim, Cpf, samples, seed)
    coefs = {}
    for j, n in enumerate(ident):
        one = slice(j, j + 1)
        coefs[n] = {"bar": b[n], "value": float(value[j]), "std": math.sqrt(max(C[j, j], 0.0)),
                    "p": pass_probability(lim[one], C[one, one])[0], "prior_free_std": None, "p_prior_free": None}
        if prior_free:
            coefs[n].update(prior_free_std=math.sqrt(max(Cpf[j, j], 0.0)),
                            p_prior_free=pass_probability(lim[one], Cpf[one, one])[0])
    return {"identified": ident, "bars": b, "probability": p, "probability_se": se,
            "probability_prior_free": ppf, "probability_prior_free_se": sepf, "coefficients": coefs,
            "target": DESIGN_TARGET,
            "method": (f"P(|e_i| <= bar_i |theta_i| for every identified coefficient), e ~ N(0, C), C the "
                       f"analysis' covariance (with its prior; and the prior-free bound); Monte-Carlo, "
                       f"{samples} draws, seed {seed}")}


def design_text(d: dict) -> str:
    """One sentence stating a design probability (``design``'s dict)."""
    if not d or not d.get("identified"):
        return "Design: no coefficient is identified by these trials, so no accuracy bar applies."
    weakest = sorted(d["coefficients"].items(), key=lambda kv: kv[1]["p"])[:3]
    return (f"Design: the chance that an efficient estimator meets every bar (linear coefficients within "
            f"{100 * LINEAR_BAR:g} %, nonlinear within {100 * NONLINEAR_BAR:g} %) on these trials is "
            f"{100 * d['probability']:.1f} % with the prior"
            + (f" ({100 * d['probability_prior_free']:.1f} % without)" if d.get("probability_prior_free") is not None
               else "") + ", "
            f"over the {len(d['identified'])} identified coefficients (target {100 * d['target']:.0f} %); weakest: "
            + ", ".join(f"{n} {100 * c['p']:.1f} % (std {100 * c['std'] / abs(c['value']):.2f} % of its value)"
                        for n, c in weakest) + ".")


# -- statistics over noise seeds ----------------------------------------------------------------

def calibration(samples: dict, z95: float = 1.959963984540054) -> dict:
    """samples: {quantity: [(error, reported std), ...]} over seeds (any units, the same for both).
    Returns {"intervals", "covered", "coverage", "ratios": {quantity: rms(error) / mean(std)},
    "coverage_ok", "ratios_ok": {quantity: bool}, "ok"} against COVERAGE_RANGE (with at least
    MIN_INTERVALS intervals) and RATIO_RANGE."""
    n = cov = 0
    ratios = {}
    for q, rows in samples.items():
        e = np.array([r[0] for r in rows], dtype=float)
        s = np.array([r[1] for r in rows], dtype=float)
        n += len(e)
        cov += int(np.count_nonzero(np.abs(e) <= z95 * s))
        ratios[q] = float(np.sqrt(np.mean(e ** 2)) / np.mean(s)) if len(e) and np.mean(s) > 0 else math.nan
    coverage = cov / n if n else math.nan
    cov_ok = n >= MIN_INTERVALS and COVERAGE_RANGE[0] <= coverage <= COVERAGE_RANGE[1]
    r_ok = {q: bool(RATIO_RANGE[0] <= r <= RATIO_RANGE[1]) for q, r in ratios.items()}
    return {"intervals": n, "covered": cov, "coverage": coverage, "ratios": ratios, "coverage_ok": bool(cov_ok),
            "ratios_ok": r_ok, "ok": bool(cov_ok and all(r_ok.values()))}


def efficiency(errors: dict, bound: dict, factor: float) -> dict:
    """errors: {coefficient: [error, ...]} over seeds; bound: {coefficient: std of the bound}
    (same units).  Returns {coefficient: {"rms", "bound", "ratio", "ok"}} with ok = rms <= factor
    x bound."""
    out = {}
    for n, e in errors.items():
        e = np.asarray(e, dtype=float)
        rms = float(np.sqrt(np.mean(e ** 2))) if len(e) else math.nan
        b = float(bound.get(n, math.nan))
        r = rms / b if b > 0 else math.nan
        out[n] = {"rms": rms, "bound": b, "ratio": r, "ok": bool(r <= factor)}
    return out


def seed_bars_chance(cov, seeds: int, factor: float, ratio_range: tuple = RATIO_RANGE,
                     samples: int = 20_000, seed: int = 0) -> dict:
    """The chance that an estimator which is exactly efficient and calibrated -- errors e ~ N(0, C)
    in every seed, C the bound, its reported std sqrt(C_ii) -- meets the per-coefficient bars of a
    study of ``seeds`` noise seeds: ratio_i = rms over the seeds of e_i / sqrt(C_ii), which is both
    the calibration ratio (rms / reported std) and the efficiency ratio (rms / bound).  With 20
    seeds each ratio is sqrt(chi2_20 / 20), so one coefficient falls outside 0.75-1.33 about 8 %
    of the time; a bar over every one of 20-30 coefficients is then met far less often than that.
    Monte-Carlo (``samples`` studies, seed ``seed``).  Returns {"calibration_ratios": P(every ratio
    in ratio_range), "efficiency": P(every ratio <= factor), "both", "samples", "seeds", "n"}."""
    C = np.asarray(cov, dtype=float)
    n = C.shape[0]
    if n == 0 or seeds < 1:
        return {"calibration_ratios": 1.0, "efficiency": 1.0, "both": 1.0, "samples": 0, "seeds": seeds, "n": n}
    sd = np.sqrt(np.clip(np.diag(C), 1e-300, None))
    R = C / np.outer(sd, sd)
    w, U = np.linalg.eigh(0.5 * (R + R.T))
    L = U * np.sqrt(np.clip(w, 0.0, None))
    rng = np.random.default_rng(seed)
    cal = eff = both = done = 0
    lo, hi = ratio_range
    while done < samples:
        m = min(2000, samples - done)
        e = rng.standard_normal((m, seeds, n)) @ L.T           # unit-variance errors, correlated as C
        r = np.sqrt(np.mean(e ** 2, axis=1))                    # (m, n) ratios
        c_ok = np.all((r >= lo) & (r <= hi), axis=1)
        e_ok = np.all(r <= factor, axis=1)
        cal += int(c_ok.sum())
        eff += int(e_ok.sum())
        both += int((c_ok & e_ok).sum())
        done += m
    return {"calibration_ratios": cal / samples, "efficiency": eff / samples, "both": both / samples,
            "samples": samples, "seeds": seeds, "n": n}


def binomial_interval(n: int, p: float, level: float = 0.95) -> tuple:
    """(lo, hi): the central ``level`` interval of Binomial(n, p): the smallest lo and largest hi
    with P(X < lo) <= (1 - level) / 2 and P(X > hi) <= (1 - level) / 2."""
    if not (0.0 <= p <= 1.0) or n < 0:
        raise ValueError(f"need n >= 0 and 0 <= p <= 1, got n={n}, p={p}")
    tail = (1.0 - level) / 2.0
    pmf = [math.comb(n, k) * p ** k * (1.0 - p) ** (n - k) for k in range(n + 1)]
    lo, acc = 0, 0.0
    while lo < n and acc + pmf[lo] <= tail:
        acc += pmf[lo]
        lo += 1
    hi, acc = n, 0.0
    while hi > 0 and acc + pmf[hi] <= tail:
        acc += pmf[hi]
        hi -= 1
    return lo, hi
