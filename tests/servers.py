"""Start a real server process (``python -m app``) on free ports with a temporary data dir.

    with running_server(tmp_path) as srv:
        httpx.get(srv.url("/api/health"))
        srv.trainee_token, srv.instructor_token, srv.ws_url("/ws/sessions/ID"), srv.viser_url

``start_server`` / ``Server.stop()`` / ``Server.kill()`` (SIGKILL) for restart tests on the same
data dir.  Tokens are passed in ACV_TRAINEE_TOKEN / ACV_INSTRUCTOR_TOKEN unless ``tokens=None``,
then the server makes them and they are read back from <data_dir>/tokens.json.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import httpx

ROOT = Path(__file__).resolve().parent.parent
TRAINEE = "trainee-token-for-tests"
INSTRUCTOR = "instructor-token-for-tests"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Server:
    proc: subprocess.Popen
    port: int
    viser_port: int | None
    data_dir: Path
    trainee_token: str
    instructor_token: str
    log_path: Path
    args: list = field(default_factory=list)

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def viser_url(self) -> str | None:
        return f"http://127.0.0.1:{self.viser_port}/" if self.viser_port else None

    def url(self, path: str) -> str:
        return self.base_url + path

    def ws_url(self, path: str) -> str:
        return f"ws://127.0.0.1:{self.port}{path}"

    def headers(self, role: str = "instructor") -> dict:
        tok = {"instructor": self.instructor_token, "trainee": self.trainee_token}[role]
        return {"Authorization": f"Bearer {tok}"}

    def log(self) -> str:
        try:
            return self.log_path.read_text()
        except OSError:
            return ""

    def stop(self, timeout: float = 10.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)


def start_server(data_dir: Path, viser: bool = True, tokens: tuple[str, str] | None = (TRAINEE, INSTRUCTOR),
                 extra_args: tuple = (), env: dict | None = None, timeout: float = 60.0,
                 prefix: tuple = ()) -> Server:
    """Start ``python -m app`` (after ``prefix``, e.g. ("nice", "-n", "5")) and wait for /api/health."""
    data_dir = Path(data_dir)
    data_dir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    vport = free_port() if viser else None
    args = [*map(str, prefix), sys.executable, "-m", "app", "--port", str(port), "--data-dir", str(data_dir)]
    args += ["--viser-port", str(vport)] if viser else ["--no-viser"]
    args += [str(a) for a in extra_args]
    e = {k: v for k, v in os.environ.items() if not k.startswith("ACV_")}
    e["PYTHONUNBUFFERED"] = "1"
    if tokens is not None:
        e["ACV_TRAINEE_TOKEN"], e["ACV_INSTRUCTOR_TOKEN"] = tokens
    e.update(env or {})
    log_path = data_dir / f"server-{port}.log"
    logf = open(log_path, "w")
    proc = subprocess.Popen(args, cwd=ROOT, env=e, stdout=logf, stderr=subprocess.STDOUT)
    logf.close()
    t_end = time.monotonic() + timeout
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited with {proc.returncode}:\n{log_path.read_text()}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        if time.monotonic() > t_end:
            proc.kill()
            raise RuntimeError(f"server did not answer in {timeout} s:\n{log_path.read_text()}")
        time.sleep(0.2)
    if tokens is None:
        stored = json.loads((data_dir / "tokens.json").read_text())
        tokens = (stored["trainee"], stored["instructor"])
    return Server(proc, port, vport, data_dir, tokens[0], tokens[1], log_path, args)


@contextmanager
def running_server(data_dir: Path, **kw) -> Iterator[Server]:
    srv = start_server(data_dir, **kw)
    try:
        yield srv
    finally:
        srv.stop()
