"""compose.yaml (a Dask scheduler, its workers and the service from the project's image) says what
the programs accept: the service's environment is valid settings naming the scheduler the workers
join, and every option of the dask commands is one they know.  (No compose engine runs here; the
file was also checked against the compose-spec JSON schema by hand, README "Scaling out".)"""
from __future__ import annotations

import subprocess
import sys

import pytest

yaml = pytest.importorskip("yaml")
pytest.importorskip("distributed")

from servers import ROOT  # noqa: E402


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load((ROOT / "compose.yaml").read_text())


def test_the_service_runs_its_jobs_on_the_scheduler_the_workers_join(compose):
    from app.core.settings import load_settings
    s = compose["services"]
    assert set(s) == {"scheduler", "worker", "service"}
    assert len({svc["image"] for svc in s.values()}) == 1 and "acv-trainer" in s["service"]["image"]
    env = {k: ("x" * 8 if "${" in str(v) else str(v)) for k, v in s["service"]["environment"].items()}
    settings = load_settings(env=env)
    port = s["scheduler"]["command"][s["scheduler"]["command"].index("--port") + 1]
    assert settings.dask_scheduler == f"tcp://scheduler:{port}"
    assert s["worker"]["command"][:3] == ["dask", "worker", settings.dask_scheduler]
    assert s["worker"]["deploy"]["replicas"] == 2
    assert s["service"]["command"] == ["acv-server"]
    for svc in s.values():                              # published on the host's loopback only
        assert all(str(p).startswith("127.0.0.1:") for p in svc.get("ports", [])), svc


@pytest.mark.parametrize("name", ["scheduler", "worker"])
def test_the_dask_commands_know_every_option(compose, name):
    cmd = compose["services"][name]["command"]
    assert cmd[:2] == ["dask", name]
    r = subprocess.run([sys.executable, "-m", "dask", name, "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for opt in (a.split("=")[0] for a in cmd[2:] if a.startswith("--")):
        assert opt in r.stdout, f"dask {name} has no option {opt}"
