"""Shared test fixtures.  Test files are grouped by package: test_sim_*, test_ident_*, test_app_*."""
from __future__ import annotations

from pathlib import Path

import pytest

ARTIFACTS = Path(__file__).parent / "artifacts"

# Browser tests: Debian's Chromium driven by playwright-python (never a browser download).
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]


def pytest_collection_modifyitems(items):
    """Marks from what a test uses: ``browser`` for a test with the Chromium fixture, ``server``
    for one in a module that starts real servers (servers.py, the Dask cluster) or subprocesses
    of the service; scripts/flake-check selects them."""
    for item in items:
        names = getattr(item, "fixturenames", ())
        mod = getattr(item, "module", None)
        if "browser" in names:
            item.add_marker(pytest.mark.browser)
        uses = {n for n in dir(mod)} if mod is not None else set()
        if uses & {"running_server", "start_server", "dask_cluster", "DaskCluster"} or "srv" in names:
            item.add_marker(pytest.mark.server)


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    """Where tests save screenshots and other artifacts (git-ignored)."""
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


@pytest.fixture(scope="module")
def browser():
    """A headless Chromium for one test module (skips when /usr/bin/chromium is missing)."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def publish_screenshot(shot: Path, name: str) -> None:
    """Copy a test screenshot to docs/img/ for the README, only when ACV_UPDATE_SCREENSHOTS=1
    (a plain test run must not modify tracked files)."""
    import os
    import shutil
    if os.environ.get("ACV_UPDATE_SCREENSHOTS") == "1":
        dest = Path(__file__).resolve().parent.parent / "docs" / "img"
        dest.mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, dest / name)


def wait_for(pred, timeout=30.0, step=0.2, what="the condition", seen=None):
    """Poll ``pred()`` until it is truthy (returned) or ``timeout`` s pass: then an AssertionError
    that says what was awaited and what was seen last (``seen()``, else pred's last value)."""
    import time
    t_end = time.monotonic() + timeout
    v = None
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    last = seen() if seen is not None else v
    raise AssertionError(f"{what} not met within {timeout:g} s; last seen: {last!r}")


PAGE_STATE = """(() => { const t = (id) => { const e = document.getElementById(id); return e ? e.textContent.trim().slice(0, 200) : null; };
  return { url: location.pathname + location.search.replace(/(token|control)=[^&]*/g, '$1=***'),
           status: t('status'), message: t('msg'), banner: t('banner-text') }; })()"""


def wait_js(page, expr: str, timeout: float = 30.0, what: str | None = None, step: float = 0.05):
    """Wait until the JavaScript expression ``expr`` is truthy in ``page`` (a page or a frame) and
    return its value; else an AssertionError naming ``what`` (default: the expression) and what
    the page showed (its status, message and banner).  It polls with ``evaluate`` (the DevTools
    protocol), not ``wait_for_function``, whose string predicates the pages' Content-Security-
    Policy refuses to evaluate (no 'unsafe-eval': app/core/csp.py)."""
    import time
    t_end = time.monotonic() + timeout
    while True:
        try:
            v = page.evaluate(f"() => {{ try {{ return ({expr}); }} catch (e) {{ return null; }} }}")
        except Exception as e:         # a navigation in progress: try again
            v = None
            if "Execution context was destroyed" not in str(e) and "navigat" not in str(e):
                raise
        if v:
            return v
        if time.monotonic() >= t_end:
            try:
                shown = page.evaluate(PAGE_STATE)
            except Exception as e:
                shown = f"(could not read the page: {e})"
            raise AssertionError(f"{what or expr} not met within {timeout:g} s; the page shows {shown}")
        time.sleep(step)


@pytest.fixture(scope="session", autouse=True)
def compiled_model_code():
    """The default model's compiled code (ident.compiled) in the cache before any server starts:
    the first run on a machine compiles it (seconds; minutes on a loaded machine), which would
    otherwise fall inside the first identification job's timeout.  Later sessions load it."""
    try:
        from ident import compiled
        compiled.warm()
    except Exception:  # noqa: BLE001 - without numba or a cache directory the Python code runs
        pass
    yield
