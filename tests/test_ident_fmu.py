"""Issue 28: the model as an FMI 2.0 co-simulation FMU (ident.fmu), checked with FMPy.

FMPy validates the FMU (its modelDescription.xml against the FMI 2.0 schema, the model
structure, start values, units) and simulates it; every output at every output step agrees with
sim's own simulation of the same model and actuator positions (sim.manoeuvres: a 10/10 zig-zag
and a 25 deg turning circle in 8 m/s wind) within 1e-6 m and 1e-8 rad.  Both for the default
model and for a model identified by a job of the service (in-process app, GET
/api/models/{id}/fmu).  Bad model files are a clear error (CLI exit 1, REST 422), never a file.
"""
from __future__ import annotations

import io
import json
import math
import os
import re
import shutil
import subprocess
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

fmpy = pytest.importorskip("fmpy")
from fmpy import read_model_description, simulate_fmu  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from app.training.protocol import derived  # noqa: E402
from ident.cli import main as acv_ident  # noqa: E402
from ident.fmu import CompilerError, FMUExportError, build_fmu  # noqa: E402
from sim import mmg  # noqa: E402
from sim.manoeuvres import turning_circle, zigzag  # noqa: E402
from sim.modelfile import DEFAULT_MODEL_PATH, model_from_dict  # noqa: E402
from sim.units import DEG, KNOT  # noqa: E402
from sim.wind import WindScenario  # noqa: E402

WIND = WindScenario(speed_mps=8.0, from_deg=45.0)
INPUTS = ("rudder_deg", "pitch_port", "pitch_stbd", "bow_thruster", "wind_speed_mps", "wind_from_deg")
OUTPUTS = ("x_m", "y_m", "heading_deg", "u_mps", "v_mps", "r_degps", "sog_kn", "cog_deg", "drift_deg")
POS_TOL_M, ANG_TOL_RAD, VEL_TOL = 1e-6, 1e-8, 1e-8
TOKENS = {"trainee": "trainee-token-fmu", "instructor": "instructor-token-fmu"}

skip_no_cc = pytest.mark.skipif(not (shutil.which("cc") or shutil.which("gcc")), reason="no C compiler")


def default_file() -> dict:
    return json.loads(DEFAULT_MODEL_PATH.read_text())


@pytest.fixture(scope="module")
def default_fmu(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("fmu") / "default.fmu"
    p.write_bytes(build_fmu(default_file()))
    return p


# -- flying the FMU against sim ------------------------------------------------------------------
def manoeuvre(model, kind: str):
    """sim's own run (every RK4 step logged): its actuator positions are the FMU's inputs."""
    if kind == "zigzag 10/10":
        return zigzag(model, 10, wind=WIND, log_dt=0.02, duration_s=150.0)
    return turning_circle(model, 25, wind=WIND, log_dt=0.02, duration_s=200.0)


def fly_fmu(path: Path, tr, start_values: dict | None = None):
    sig = np.zeros(len(tr.t), dtype=[("time", float)] + [(n, float) for n in INPUTS])
    sig["time"] = tr.t
    sig["rudder_deg"], sig["pitch_port"], sig["pitch_stbd"] = tr.u[:, 0] / DEG, tr.u[:, 1], tr.u[:, 2]
    sig["bow_thruster"], sig["wind_speed_mps"], sig["wind_from_deg"] = tr.u[:, 3], tr.wind[:, 0], tr.wind[:, 1] / DEG
    x0 = tr.x[0]
    sv = {"x0_m": x0[0], "y0_m": x0[1], "heading0_deg": x0[2] / DEG, "u0_mps": x0[3], "v0_mps": x0[4],
          "r0_degps": x0[5] / DEG, **(start_values or {})}
    return simulate_fmu(str(path), stop_time=float(tr.t[-1]), output_interval=0.02, input=sig, start_values=sv,
                        output=list(OUTPUTS))


def _angle_err(a_deg, b_rad):
    return np.abs((np.asarray(a_deg) * DEG - b_rad + math.pi) % (2 * math.pi) - math.pi)


def assert_agrees(res, tr) -> dict:
    """Every output at every output step against sim's state (the derived outputs as the sessions'
    state messages compute them, app.training.protocol.derived); the largest errors."""
    assert len(res) == len(tr.t) and np.allclose(res["time"], tr.t, atol=1e-9)
    x = tr.x
    snaps = [{"psi": s[2], "u": s[3], "v": s[4], "wind": w} for s, w in zip(x, tr.wind)]
    cog_sog = np.array([derived(s)[:2] for s in snaps])
    drift = np.where((x[:, 3] != 0) | (x[:, 4] != 0), np.arctan2(-x[:, 4], x[:, 3]), 0.0)
    err = {
        "x_m": np.max(np.abs(res["x_m"] - x[:, 0])), "y_m": np.max(np.abs(res["y_m"] - x[:, 1])),
        "heading_deg": np.max(_angle_err(res["heading_deg"], x[:, 2])),
        "u_mps": np.max(np.abs(res["u_mps"] - x[:, 3])), "v_mps": np.max(np.abs(res["v_mps"] - x[:, 4])),
        "r_degps": np.max(np.abs(res["r_degps"] * DEG - x[:, 5])),
        "sog_kn": np.max(np.abs(res["sog_kn"] * KNOT - cog_sog[:, 1])),
        "cog_deg": np.max(_angle_err(res["cog_deg"], cog_sog[:, 0] * DEG)),
        "drift_deg": np.max(_angle_err(res["drift_deg"], drift)),
    }
    tol = {"x_m": POS_TOL_M, "y_m": POS_TOL_M, "u_mps": VEL_TOL, "v_mps": VEL_TOL, "sog_kn": VEL_TOL}
    bad = {k: e for k, e in err.items() if not e <= tol.get(k, ANG_TOL_RAD)}
    assert not bad, f"outputs off sim's trajectory: {bad}"
    assert np.all((res["heading_deg"] >= 0) & (res["heading_deg"] < 360))
    assert np.all((res["cog_deg"] >= 0) & (res["cog_deg"] < 360))
    return err


@skip_no_cc
def test_fmpy_validates_the_default_models_fmu(default_fmu):
    assert validate_fmu(str(default_fmu)) == []
    md = read_model_description(str(default_fmu), validate=True)
    assert md.fmiVersion == "2.0" and md.coSimulation is not None and md.modelExchange is None
    by = {v.name: v for v in md.modelVariables}
    assert [v.name for v in md.modelVariables if v.causality == "input"] == list(INPUTS)
    assert [v.name for v in md.modelVariables if v.causality == "output"] == list(OUTPUTS)
    d = default_file()
    for name in ("x0_m", "y0_m", "heading0_deg", "u0_mps", "v0_mps", "r0_degps", *d["coefficients"]):
        assert by[name].causality == "parameter", name
    for t in mmg.STRUCTURES[d["structure"]]:       # one parameter a coefficient: value, unit, term
        v = by[t.name]
        assert float(v.start) == d["coefficients"][t.name]
        assert (v.unit or "-") == t.unit and t.cite in v.description
    assert by["rudder_deg"].unit == "deg" and by["sog_kn"].unit == "kn" and by["r_degps"].unit == "deg/s"
    units = {u.name: u.baseUnit for u in md.unitDefinitions}       # SI base units, for the tools' conversions
    assert (units["N s^2/m^2"].kg, units["N s^2/m^2"].m, units["N s^2/m^2"].s) == (1, -1, 0)
    assert (units["N m/rad"].kg, units["N m/rad"].m, units["N m/rad"].s, units["N m/rad"].rad) == (1, 2, -2, -1)
    assert units["deg"].rad == 1 and units["deg"].factor == pytest.approx(math.pi / 180)
    assert units["kn"].factor == pytest.approx(1852 / 3600) and (units["kn"].m, units["kn"].s) == (1, -1)
    with zipfile.ZipFile(default_fmu) as z:
        ident = md.coSimulation.modelIdentifier
        assert {f"binaries/linux64/{ident}.so", f"sources/{ident}.c", "modelDescription.xml"} <= set(z.namelist())
        assert json.loads(z.read("resources/model.json")) == d


@skip_no_cc
@pytest.mark.parametrize("kind", ["zigzag 10/10", "turning circle 25"])
def test_the_default_models_fmu_flies_as_sim_does(default_fmu, kind):
    model = model_from_dict(default_file())
    tr = manoeuvre(model, kind)
    assert np.ptp(tr.u[:, 0]) > 0 and tr.wind[0, 0] == 8.0        # the rudder moves; the wind blows
    res = fly_fmu(default_fmu, tr)
    err = assert_agrees(res, tr)
    print(kind, {k: f"{e:.1e}" for k, e in err.items()})
    if kind.startswith("turning"):
        assert np.ptp(res["heading_deg"]) > 300                      # it did turn round


@skip_no_cc
def test_the_coefficients_are_parameters_of_the_fmu(default_fmu):
    """A coefficient set at the FMU flies as the model file with that coefficient does."""
    d = default_file()
    d["coefficients"]["N_Hr"] *= 0.5
    changed = model_from_dict(d)
    tr = manoeuvre(changed, "turning circle 25")
    res = fly_fmu(default_fmu, tr, {"N_Hr": d["coefficients"]["N_Hr"]})
    assert_agrees(res, tr)
    base = fly_fmu(default_fmu, tr)                               # with the FMU's own value: elsewhere
    assert np.max(np.hypot(base["x_m"] - tr.x[:, 0], base["y_m"] - tr.x[:, 1])) > 1.0


@skip_no_cc
def test_communication_steps_longer_than_the_internal_step(default_fmu):
    """A 0.1 s communication step is integrated in five RK4 steps of rk4_step_s = 0.02 s: the same
    trajectory as sim's at 0.02 s with the inputs held for 0.1 s."""
    from sim.integrate import Actuators, simulate
    from sim.manoeuvres import Hold, initial_state
    model = model_from_dict(default_file())
    fast = Actuators(rudder_rate=1e9, pitch_rate=1e9, bow_rate=1e9)     # positions, no rate limit
    tr = simulate(model, initial_state(25.0), Hold(15 * DEG, 0.6, 0.5, 0.2), 60.0, 0.02, WIND, 0.1, fast)
    sig = np.zeros(len(tr.t), dtype=[("time", float)] + [(n, float) for n in INPUTS])
    sig["time"], sig["rudder_deg"], sig["pitch_port"], sig["pitch_stbd"] = tr.t, 15.0, 0.6, 0.5
    sig["bow_thruster"], sig["wind_speed_mps"], sig["wind_from_deg"] = 0.2, 8.0, 45.0
    res = simulate_fmu(str(default_fmu), stop_time=60.0, output_interval=0.1, input=sig,
                       start_values={"u0_mps": tr.x[0, 3]}, output=list(OUTPUTS))
    assert np.max(np.abs(res["x_m"] - tr.x[:, 0])) < POS_TOL_M
    assert np.max(_angle_err(res["heading_deg"], tr.x[:, 2])) < ANG_TOL_RAD


# -- determinism, sources, headers ---------------------------------------------------------------
@skip_no_cc
def test_the_same_model_gives_the_same_file_and_another_model_another_guid(default_fmu, tmp_path):
    assert build_fmu(default_file()) == default_fmu.read_bytes()
    out = tmp_path / "craft.fmu"
    assert acv_ident(["export-fmu", str(DEFAULT_MODEL_PATH), "-o", str(out)]) == 0
    assert out.read_bytes() == default_fmu.read_bytes()
    d = default_file()
    d["coefficients"]["X_Hu"] += 1.0
    guid = lambda data: read_model_description(io.BytesIO(data)).guid  # noqa: E731
    assert guid(build_fmu(d, sources_only=True)) != guid(default_fmu.read_bytes())
    with zipfile.ZipFile(default_fmu) as z:
        assert {i.date_time for i in z.infolist()} == {(1980, 1, 1, 0, 0, 0)}


@skip_no_cc
def test_the_sources_compile_against_the_standards_headers(default_fmu, tmp_path):
    """The C file with the FMI 2.0 headers FMPy ships (fmi2Functions.h) instead of its own
    declarations: every exported function has the standard's signature."""
    headers = Path(fmpy.__file__).parent / "c-code"
    assert (headers / "fmi2Functions.h").is_file()
    with zipfile.ZipFile(default_fmu) as z:
        name = next(n for n in z.namelist() if n.startswith("sources/"))
        (tmp_path / "m.c").write_bytes(z.read(name))
    cc = shutil.which("cc") or shutil.which("gcc")
    r = subprocess.run([cc, "-std=c99", "-Wall", "-Werror", "-Wno-unused-variable", "-fsyntax-only",
                        "-DACV_FMI2_HEADERS", f"-I{headers}", "m.c"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[:3000]


def test_without_a_compiler_a_clear_error_or_the_sources_alone(monkeypatch, tmp_path):
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    with pytest.raises(CompilerError, match="no C compiler"):
        build_fmu(default_file())
    data = build_fmu(default_file(), sources_only=True)
    with zipfile.ZipFile(io.BytesIO(data)) as z:
        assert not [n for n in z.namelist() if n.startswith("binaries/")]
    p = tmp_path / "src.fmu"
    p.write_bytes(data)
    assert validate_fmu(str(p)) == []
    out = tmp_path / "cli.fmu"
    assert acv_ident(["export-fmu", str(DEFAULT_MODEL_PATH), "-o", str(out)]) == 1 and not out.exists()
    assert acv_ident(["export-fmu", str(DEFAULT_MODEL_PATH), "-o", str(out), "--sources-only"]) == 0
    assert out.read_bytes() == data


# -- bad model files -----------------------------------------------------------------------------
def _bad(edit):
    d = default_file()
    edit(d)
    return d


BAD = {
    "missing coefficient": (lambda d: d["coefficients"].pop("Y_Hv"), "missing coefficient(s) Y_Hv"),
    "string coefficient": (lambda d: d["coefficients"].__setitem__("N_Ar", "12"), "'N_Ar' must be a finite number"),
    "NaN coefficient": (lambda d: d["coefficients"].__setitem__("X_Au", float("nan")), "'X_Au' must be a finite"),
    "boolean coefficient": (lambda d: d["coefficients"].__setitem__("X_Au", True), "'X_Au' must be a finite"),
    "unknown coefficient": (lambda d: d["coefficients"].__setitem__("X_Magic", 1.0), "unknown coefficient(s) X_Magic"),
    "physics model": (lambda d: d.__setitem__("structure", "lcac-physics-v1"), "cannot be exported"),
    "no coefficients": (lambda d: d.pop("coefficients"), "'coefficients' must be an object"),
    "zero mass": (lambda d: d["constants"].__setitem__("mass", 0.0), "mass + m_x must be positive"),
    "string constant": (lambda d: d["constants"]["propulsion"].__setitem__("T_max", "big"),
                        "constants.propulsion.T_max must be a finite number"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_model_file_is_a_clear_error_and_no_file(case, tmp_path, capsys):
    edit, message = BAD[case]
    d = _bad(edit)
    with pytest.raises(FMUExportError, match=re.escape(message)):
        build_fmu(d, sources_only=True)
    src = tmp_path / "bad.json"
    src.write_text(json.dumps(d))
    out = tmp_path / "bad.fmu"
    assert acv_ident(["export-fmu", str(src), "-o", str(out)]) == 1
    err = capsys.readouterr().err
    assert message in err and str(src) in err and not out.exists()


# -- the service: an identified model's FMU over REST (in-process app) ---------------------------
@pytest.fixture(scope="module")
def service(tmp_path_factory):
    from fastapi.testclient import TestClient

    from app.core.settings import load_settings
    from app.main import create_app
    from sim.triallog import TrialLog, write_trial_log
    d = tmp_path_factory.mktemp("acv-fmu-app")
    settings = load_settings({"data_dir": d, "viser": False, "physics_process": False, "predictor_process": False,
                              "trainee_token": TOKENS["trainee"], "instructor_token": TOKENS["instructor"]}, env={})
    log = d / "zz.csv"
    write_trial_log(TrialLog.from_trajectory(zigzag(model_from_dict(default_file()), 20, duration_s=40.0)), log)
    with TestClient(create_app(settings)) as c:
        h = {"Authorization": f"Bearer {TOKENS['instructor']}"}
        r = c.post("/api/trials", files={"file": ("zz.csv", log.read_bytes(), "text/csv")}, headers=h)
        assert r.status_code == 201, r.text
        r = c.post("/api/identifications", json={"trial_ids": [r.json()["id"]], "method": "ls"}, headers=h)
        assert r.status_code == 202, r.text
        jid, t_end = r.json()["id"], time.monotonic() + 120
        while (j := c.get(f"/api/identifications/{jid}", headers=h).json())["status"] not in ("done", "failed"):
            assert time.monotonic() < t_end, j
            time.sleep(0.2)
        assert j["status"] == "done", j
        yield c, j["model_id"], d


def _get_fmu(c, model_id: str, role: str = "trainee"):
    return c.get(f"/api/models/{model_id}/fmu", headers={"Authorization": f"Bearer {TOKENS[role]}"})


@skip_no_cc
def test_an_identified_models_fmu_over_rest_flies_as_sim_does(service, tmp_path):
    c, mid, _ = service
    r = _get_fmu(c, mid)                                           # any role
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/octet-stream" and ".fmu" in r.headers["content-disposition"]
    p = tmp_path / "identified.fmu"
    p.write_bytes(r.content)
    assert validate_fmu(str(p)) == []
    mf = c.get(f"/api/models/{mid}", headers={"Authorization": f"Bearer {TOKENS['trainee']}"}).json()
    assert r.content == build_fmu(mf)                              # the stored model file's FMU
    model = model_from_dict(mf)
    assert model.coefficients != model_from_dict(default_file()).coefficients
    for kind in ("zigzag 10/10", "turning circle 25"):
        tr = manoeuvre(model, kind)
        assert_agrees(fly_fmu(p, tr), tr)
    d = _get_fmu(c, "default", "instructor")
    assert d.status_code == 200 and d.content == build_fmu(default_file())


def test_rest_errors_are_4xx(service):
    c, mid, data_dir = service
    op = c.get("/openapi.json").json()["paths"]["/api/models/{model_id}/fmu"]["get"]
    assert {"200", "401", "404", "422", "429", "503"} <= set(op["responses"])       # every answer documented
    assert "application/octet-stream" in op["responses"]["200"]["content"]
    assert _get_fmu(c, "no-such-model").status_code == 404
    assert c.get(f"/api/models/{mid}/fmu").status_code == 401
    path = data_dir / "models" / mid / "model.json"
    good = path.read_text()
    try:
        bad = json.loads(good)
        del bad["coefficients"]["X_Hu"]
        path.write_text(json.dumps(bad))                           # a stored file with a coefficient missing
        r = _get_fmu(c, mid)
        assert r.status_code == 422 and "missing coefficient(s) X_Hu" in r.json()["detail"], r.text
        path.write_text("{not json")
        r = _get_fmu(c, mid)
        assert r.status_code == 422 and "cannot be read" in r.json()["detail"], r.text
    finally:
        path.write_text(good)
    st = c.app.state
    st.fmu_exports_busy = st.settings.fmu_exports                  # as many being built as allowed
    try:
        r = _get_fmu(c, mid)
        assert r.status_code == 429 and r.headers["retry-after"] and "ACV_FMU_EXPORTS" in r.json()["detail"]
    finally:
        st.fmu_exports_busy = 0
    if shutil.which("cc") or shutil.which("gcc"):
        assert _get_fmu(c, mid).status_code == 200


def test_rest_without_a_compiler_is_503(service, monkeypatch):
    c, mid, _ = service
    monkeypatch.setenv("CC", os.path.join("/nonexistent", "cc"))
    r = _get_fmu(c, mid)
    assert r.status_code == 503 and "no C compiler" in r.json()["detail"] and "sources_only" in r.json()["detail"]
    r = c.get(f"/api/models/{mid}/fmu?sources_only=true", headers={"Authorization": f"Bearer {TOKENS['trainee']}"})
    assert r.status_code == 200
    mf = c.get(f"/api/models/{mid}", headers={"Authorization": f"Bearer {TOKENS['trainee']}"}).json()
    assert r.content == build_fmu(mf, sources_only=True)
    with zipfile.ZipFile(io.BytesIO(r.content)) as z:
        assert not [n for n in z.namelist() if n.startswith("binaries/")]
