"""The README's example commands give what the README says (issue 11, item 18).

Every ``acv-sim`` / ``acv-ident`` line (and the ``printf`` that writes a schedule) of README.md's
code blocks runs, in order, in a temporary directory, as a shell would run it; then:

- every zig-zag it makes has its full metrics (two overshoots and the period, not "n/a");
- the metrics the README's tables quote are the ones the commands named above them print;
- every file the README names as ``--out`` / ``--report`` is written, and each command exits 0.

Small durations where the README's own flags allow: ``ident-input --duration-s`` is shortened,
and ``acv-ident`` reads the first 60 s of each log (the fit's cost grows with the samples; what
is checked there is that the README's command line works and writes what it says).
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
RUNNABLE = ("acv-sim ", "acv-ident ", "printf ")
NEEDS_SERVICE = ("acv-sim stream ",)   # sends to a running service: tests/test_app_telemetry.py runs it
IDENT_S = 60.0           # seconds of each log acv-ident reads here

# the README's metric-table rows -> the keys acv-sim prints
TABLE_KEYS = {
    "first overshoot (deg)": "first_overshoot_deg",
    "first overshoot time (s from execute)": "first_overshoot_time_s",
    "second overshoot (deg)": "second_overshoot_deg",
    "second overshoot time (s)": "second_overshoot_time_s",
    "reach time (s)": "reach_time_s",
    "period (s)": "period_s",
    "advance (m)": "advance_m",
    "transfer (m)": "transfer_m",
    "tactical diameter (m)": "tactical_diameter_m",
    "steady radius (m, circle fit)": "steady_radius_m",
    "steady speed (kn)": "steady_speed_kn",
    "drift (deg)": "drift_deg",
    "yaw rate (deg/s)": "yaw_rate_degps",
}
ZIGZAG_FULL = ("first_overshoot_deg", "second_overshoot_deg", "second_overshoot_time_s", "period_s")


def readme_commands(text: str) -> list[str]:
    """The runnable lines of the README's fenced code blocks (without their trailing comments),
    then the acv-sim / acv-ident commands quoted in its prose (`acv-sim ...`)."""
    out = []
    for block in re.findall(r"^```[a-z]*\n(.*?)^```", text, flags=re.S | re.M):
        for line in block.splitlines():
            line = re.sub(r"\s+#.*$", "", line).strip()
            if line.startswith(RUNNABLE) and not line.startswith(NEEDS_SERVICE):
                out.append(line)
    prose = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
    out += [c for c in re.findall(r"`((?:acv-sim|acv-ident) [^`]+)`", prose)
            if c not in out and not c.startswith(NEEDS_SERVICE)]
    return out


def metrics_table(stdout: str) -> dict[str, tuple[str, str]]:
    """acv-sim's printed table: metric -> (simulated, logged)."""
    rows = {}
    for line in stdout.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 3:
            rows[cells[0]] = (cells[1], cells[2])
    return rows


def readme_tables(text: str) -> list[tuple[str, dict[str, tuple[str, str]]]]:
    """The README's metric tables, each with the acv-sim command its paragraph names for it."""
    m = re.search(r"Metrics printed by `(acv-sim [^`]+)` and\s+`(acv-sim [^`]+)`", text)
    assert m, "the README's metrics paragraph names no commands"
    tables = re.findall(r"^\| ([^|]+) \| sim \| log \|\n\|---\|---\|---\|\n((?:\|.*\|\n)+)", text, flags=re.M)
    assert len(tables) == 2, tables
    out = []
    for cmd, (_, body) in zip(m.groups(), tables):
        rows = {}
        for line in body.splitlines():
            name, sim, log = [c.strip() for c in line.strip().strip("|").split("|")]
            rows[TABLE_KEYS[name]] = (sim, log)
        out.append((cmd, rows))
    return out


def trim_log(path: Path, seconds: float) -> None:
    lines = path.read_text().splitlines(keepends=True)
    head = [ln for ln in lines if ln.startswith("#")]
    rows = [ln for ln in lines if not ln.startswith("#")]
    keep = [rows[0]] + [ln for ln in rows[1:] if float(ln.split(",", 1)[0]) <= seconds]
    path.write_text("".join(head + keep))


def run(line: str, cwd: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"   # the venv's acv-sim
    env["MPLBACKEND"] = "Agg"
    return subprocess.run(["bash", "-c", line], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def outputs(tmp_path_factory) -> dict[str, tuple[subprocess.CompletedProcess, Path]]:
    d = tmp_path_factory.mktemp("readme")
    text = README.read_text()
    lines = readme_commands(text)
    out = {}
    for line in lines:
        cmd = line
        if " ident-input " in f" {cmd} ":
            cmd = re.sub(r"--duration-s\s+\S+", "--duration-s 30", cmd)
        if cmd.startswith("acv-ident "):
            for name in re.findall(r"(\S+\.csv)\b", cmd):
                if (d / name).exists() and not (d / f".{name}.trimmed").exists():
                    trim_log(d / name, IDENT_S)
                    (d / f".{name}.trimmed").touch()
        out[line] = (run(cmd, d), d)
    return out


def test_readme_commands_run(outputs):
    assert any(k.startswith("acv-ident fit") for k in outputs) and any(k.startswith("acv-ident validate") for k in outputs)
    bad = []
    for line, (p, d) in outputs.items():
        if p.returncode != 0:
            bad.append(f"{line}: exit {p.returncode}: {p.stderr.strip().splitlines()[-1:]}")
            continue
        for flag in ("--out", "--report", "--json"):
            for name in re.findall(rf"{flag}\s+(\S+)", line):
                if not ((d / name).is_file() and (d / name).stat().st_size > 0):
                    bad.append(f"{line}: wrote no {name}")
        if line.startswith("acv-ident validate"):
            v = json.loads(p.stdout)
            if len(v["trials"]) != len(re.findall(r"\S+\.csv", line)):
                bad.append(f"{line}: {len(v['trials'])} trials validated")
    assert not bad, "\n".join(bad)


def test_readme_zigzags_give_every_metric(outputs):
    zigzags = [k for k in outputs if k.startswith("acv-sim zigzag")]
    assert zigzags
    bad = []
    for line in zigzags:
        table = metrics_table(outputs[line][0].stdout)
        bad += [f"{line}: {key} = {table.get(key)}" for key in ZIGZAG_FULL
                if key not in table or "n/a" in table[key]]
    assert not bad, "\n".join(bad)


def test_readme_metric_tables_match_the_commands(outputs):
    for cmd, rows in readme_tables(README.read_text()):
        printed = metrics_table(outputs[cmd][0].stdout)
        for key, (sim, log) in rows.items():
            assert printed.get(key) == (sim, log), f"{cmd}: {key}: README {sim}/{log}, printed {printed.get(key)}"
