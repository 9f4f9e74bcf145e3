"""Record a benchmark's figures in docs/benchmarks.md, in a section of its own.

Each benchmark script calls ``record("name", markdown)``; the text between
``<!-- bench:name -->`` and ``<!-- /bench:name -->`` is replaced (appended if new),
with the machine and the date, so scripts never overwrite each other's results.
"""
from __future__ import annotations

import datetime as _dt
import os
import platform
import re
import subprocess
from pathlib import Path

DOC = Path(__file__).resolve().parent.parent / "docs" / "benchmarks.md"
HEAD = "# Benchmarks\n\nFigures measured by the scripts in bench/; each section says the command, the machine and the date.\n"


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=DOC.parent).stdout.strip()
    except OSError:
        commit = "?"
    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"{platform.system()} {platform.release()}, commit {commit or '?'}")


def record(name: str, body: str, command: str) -> None:
    DOC.parent.mkdir(exist_ok=True)
    text = DOC.read_text() if DOC.exists() else HEAD
    block = (f"<!-- bench:{name} -->\n## {name}\n\nCommand: `{command}`  \n"
             f"Machine: {machine()}  \nDate: {_dt.datetime.now().strftime('%Y-%m-%d %H:%M')}\n\n"
             f"{body.strip()}\n<!-- /bench:{name} -->")
    pat = re.compile(rf"<!-- bench:{re.escape(name)} -->.*?<!-- /bench:{re.escape(name)} -->", re.S)
    text = pat.sub(lambda _m: block, text) if pat.search(text) else text.rstrip() + "\n\n" + block + "\n"
    DOC.write_text(text)
