"""ident.validate: re-simulation of held-out manoeuvres, open and closed loop."""
import pytest

from ident.trials import reference_model, turning_trial, zigzag_trial
from ident.validate import ValidationError, validate


@pytest.fixture(scope="module")
def setup():
    m = reference_model()
    logs = [zigzag_trial(m, 20.0, duration_s=90.0), turning_trial(m, 20.0, duration_s=120.0)]
    return m, logs


def test_truth_against_its_own_noise_free_logs_has_zero_error(setup):
    m, logs = setup
    for truth in (None, m):
        v = validate(m, logs, truth=truth)
        for tr in v["trials"]:
            assert all(val == 0.0 for val in tr["closed_loop"].values()), tr["closed_loop"]
            for c in tr["metrics"]["compare"].values():
                assert c["difference"] == 0.0
            assert tr["metrics"]["compare"], "no metric compared"
    # open loop through the logged (sampled) controls: zero against the truth flown the same way,
    # and close to the log itself
    v = validate(m, logs, truth=m)
    assert all(val == 0.0 for tr in v["trials"] for val in tr["open_loop"].values())
    v = validate(m, logs)
    for tr in v["trials"]:
        assert tr["open_loop"]["heading_max_deg"] < 0.1 and tr["open_loop"]["track_max_m"] < 1.0


def test_perturbed_model_has_positive_errors(setup):
    m, logs = setup
    bad = m.with_coefficients(m.theta * 1.1)
    v = validate(bad, logs, truth=m)
    zz, tc = v["trials"]
    for tr in (zz, tc):
        for run in ("open_loop", "closed_loop"):
            assert tr[run]["heading_rms_deg"] > 0.1 and tr[run]["track_max_m"] > 1.0
    assert zz["metrics"]["compare"]["first_overshoot_deg"]["difference"] != 0.0
    assert tc["metrics"]["compare"]["tactical_diameter_m"]["difference"] != 0.0
    assert zz["reference"] == "truth"


def test_unrecognised_manoeuvre_is_open_loop_only(setup):
    m, logs = setup
    log = logs[0].copy(meta={"manoeuvre": "free sailing"})
    tr = validate(m, [log])["trials"][0]
    assert tr["closed_loop"] is None and "open-loop" in tr["note"]


def test_no_logs_is_a_clear_error(setup):
    with pytest.raises(ValidationError, match="no held-out"):
        validate(setup[0], [])
