"""ident.trials.informative_set: the issue's fit set plus the trials ident.advice recommends."""
from __future__ import annotations

import numpy as np
import pytest

from ident.trials import fit_set, informative_set, reference_model
from sim.noise import NoiseModel


@pytest.fixture(scope="module")
def model():
    return reference_model()


@pytest.fixture(scope="module")
def noisy(model):
    return informative_set(model, noise=NoiseModel(), seed=100)


def test_manoeuvres(model):
    logs = informative_set(model)
    names = [lg.meta["manoeuvre"] for lg in logs]
    assert names == ["zigzag 5/5", "zigzag 15/15", "zigzag 25/25", "turning circle 25",
                     "identification input", "zigzag 15/15"]
    assert logs[4].meta["wind"]["speed_mps"] == 0.0
    assert logs[4].t[-1] - logs[4].t[0] == pytest.approx(240.0)
    assert float(np.ptp(logs[4].pitch_p)) > 0.3            # the pitch does change
    assert logs[5].meta["wind"]["speed_mps"] == 10.0 and logs[5].meta["wind"]["from_deg"] == 90.0
    short = informative_set(model, crosswind_zigzag=False)
    assert [lg.meta["manoeuvre"] for lg in short] == names[:5]


def test_identification_input_is_advice_candidate(model):
    """The extra trial is the one ident.advice ranks: the same samples as its candidate (advice flies
    its candidates with ident.compiled's loop, the simulator's steps: equal to rounding)."""
    from ident.advice import candidate_trials
    cand = dict(candidate_trials(model))["identification input with pitch changes (240 s), calm"]
    mine = informative_set(model, crosswind_zigzag=False)[4]
    np.testing.assert_array_equal(mine.t, cand.t)
    for ch in ("rudder", "pitch_p", "pitch_s", "bow"):
        np.testing.assert_array_equal(getattr(mine, ch), getattr(cand, ch))
    for ch in ("x", "y", "psi", "u", "v", "r"):
        np.testing.assert_allclose(getattr(mine, ch), getattr(cand, ch), rtol=0, atol=1e-9)


def test_noise_seeds(model, noisy):
    """The first four trials carry exactly fit_set's noise; the extra ones their own seeds."""
    base = fit_set(model, noise=NoiseModel(), seed=100)
    for a, b in zip(noisy[:4], base):
        np.testing.assert_array_equal(a.u, b.u)
        assert a.meta["noise"] == b.meta["noise"]
    seeds = [lg.meta["noise"].split("seed=")[1].split(":")[0] for lg in noisy]
    assert seeds == [str(100 + k) for k in range(6)]
    clean = informative_set(model)
    e4 = noisy[4].u - clean[4].u
    e5 = noisy[5].u - clean[5].u
    e0 = noisy[0].u - clean[0].u
    assert np.std(e4) == pytest.approx(0.05, rel=0.1)
    assert not np.allclose(e4[:len(e5)], e5) and not np.allclose(e4[:len(e0)], e0[:len(e4)])
