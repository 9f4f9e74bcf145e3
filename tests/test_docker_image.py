"""The service image: scripts/build-image builds it (Debian base from mmdebstrap, buildah bud
--layers), scripts/image-smoke starts the service in it and talks to it over REST.

Needs root and mmdebstrap, podman and buildah (apt-get install mmdebstrap podman buildah), and
Debian's archive and the package index for the first build; skipped otherwise, or when
ACV_SKIP_IMAGE_TEST is set.  Measured on the 2-core development machine (quiet / busy): the base
image 82 / 253 s (once; it stays in podman's storage), the image 135 / 270 s from scratch, 40 / 56 s
after a change to the code (the dependency layer comes from the cache), 6-8 s unchanged; the
smoke test 19-41 s.  So about 50 s with a warm cache, up to about 10 min the first time.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TOOLS = ("mmdebstrap", "podman", "buildah")
BUILD_TIMEOUT_S = 1800      # a first build on a busy machine; cached builds take seconds
SMOKE_TIMEOUT_S = 300


def _skip_reason() -> str | None:
    if os.environ.get("ACV_SKIP_IMAGE_TEST"):
        return "ACV_SKIP_IMAGE_TEST is set"
    if os.geteuid() != 0:
        return "not root: the image is built with mmdebstrap, podman and buildah as root (scripts/build-image)"
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        return f"{', '.join(missing)} missing (apt-get install {' '.join(TOOLS)}, or run scripts/build-image once)"
    return None


pytestmark = pytest.mark.skipif(_skip_reason() is not None, reason=_skip_reason() or "")


def _run(cmd: list[str], timeout: float, env: dict) -> tuple[int, str, float]:
    """Run a script in a process group of its own; past the timeout, SIGTERM to that group (the
    scripts clean up: image-smoke stops the service and removes its container), then SIGKILL."""
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            _, err = p.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            _, err = p.communicate()
        pytest.fail(f"{cmd[0]} took more than {timeout:.0f} s:\n{err[-4000:]}")
    return p.returncode, err, time.monotonic() - t0


def test_image_builds_and_serves():
    # A tag of this checkout's own, so that two checkouts testing at once do not run each other's
    # image; the layers (and the base image) are shared through the cache.
    tag = "test-" + hashlib.sha1(str(ROOT).encode()).hexdigest()[:8]
    env = {**os.environ, "ACV_IMAGE": f"localhost/acv-trainer:{tag}"}
    rc, build, build_s = _run([str(ROOT / "scripts" / "build-image")], BUILD_TIMEOUT_S, env)
    assert rc == 0, f"scripts/build-image failed after {build_s:.0f} s:\n{build[-6000:]}"
    assert "built in" in build
    rc, smoke, smoke_s = _run([str(ROOT / "scripts" / "image-smoke")], SMOKE_TIMEOUT_S, env)
    assert rc == 0, f"scripts/image-smoke failed after {smoke_s:.0f} s:\n{smoke[-6000:]}"
    for what in ("numba kernel loaded from the image's cache", "/api/health answered",
                 "POST /api/sessions (instructor token): 201", "DELETE /api/sessions/",
                 "owned by uid 10001", "shut down on SIGTERM", "passed in"):
        assert what in smoke, f"{what!r} missing from the smoke test's output:\n{smoke}"
