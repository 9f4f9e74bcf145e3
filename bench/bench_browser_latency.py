"""Key press to acknowledged command, and the 20 Hz state stream, at the trainee page in a real
Chromium with software WebGL and the 3D view on (issue 12, "Responsiveness").  Not a test.

Starts a real server process (``python -m app``, viser on) on free ports, opens the trainee page
in Debian's Chromium (playwright-python, the browser tests' flags: SwiftShader WebGL, no GPU)
and steers for ``--seconds`` (default 60) with scripted key presses: taps of ->/<- (each key
held ``--tap-ms``, default 80 ms, about a human tap) every 0.2-0.4 s keeping the rudder inside
its limits, and a 0.6-1.2 s hold of one of them every 5 s.  An init script in the page records,
on the page's own clock (performance.now):

- each key's keydown and keyup (the event's timeStamp: when Chromium took the input, so a busy
  main thread that handles it late still counts) and when the handler ran;
- each command the page sends (its seq, and the key event that sent it);
- the arrival of every WebSocket message at the page (``ack_seq`` of the states);
- the page's long tasks (main thread busy over 50 ms, PerformanceObserver 'longtask').

Figures: key press (keydown) to the first state whose ack_seq is at least the command's seq,
p50/p95/p99/max over the taps; the same from the moment the command left the page (socket,
server, physics tick, back); the largest gap between state frames at the page; the page's long
tasks.  Goals (issue 12): keydown -> ack p95 < 100 ms, p99 < 200 ms; no state gap over 250 ms.

    python bench/bench_browser_latency.py [--seconds 60] [--view 3d|all|chart] [--query isolate=0]
                                          [--tap-ms 80] [--record NAME]

``--record NAME`` writes the figures to docs/benchmarks.md (section NAME).  The load average
(``uptime``) before and after is printed and recorded: other work on the machine counts.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from conftest import CHROMIUM, CHROMIUM_ARGS  # noqa: E402
from servers import running_server  # noqa: E402

HOLD_MS = 300       # a key up this long after its key down ends a hold, not a tap
GOALS = {"p95_ms": 100.0, "p99_ms": 200.0, "gap_ms": 250.0}

INSTRUMENT = r"""
(() => {
  const B = window.__bench = { keys: [], sent: [], msgs: [], long: [], t0: performance.now(), origin: performance.timeOrigin };
  const down = {};
  for (const type of ["keydown", "keyup"]) {
    window.addEventListener(type, (ev) => {
      if (ev.repeat) return;
      if (type === "keydown") down[ev.key] = ev.timeStamp;
      B.keys.push([type, ev.key, ev.timeStamp, performance.now()]);
    }, true);
  }
  const WS = window.WebSocket;
  class BenchSocket extends WS {
    constructor(...a) {
      super(...a);
      this.addEventListener("message", (ev) => {
        const t = performance.now(), d = ev.data;
        const ty = /"type":"(\w+)"/.exec(d), a = /"ack_seq":(\d+|null)/.exec(d);
        B.msgs.push([t, ty ? ty[1] : "?", a && a[1] !== "null" ? +a[1] : null]);
      });
    }
    send(data) {
      try {
        const m = JSON.parse(data);
        if (m.type === "command") {
          const ev = window.event;
          const k = ev && (ev.type === "keydown" || ev.type === "keyup") ? ev.key : null;
          B.sent.push([m.seq, performance.now(), ev ? ev.type : "timer", k, k ? down[k] : null, ev ? ev.timeStamp : null]);
        }
      } catch (e) { /* not JSON */ }
      super.send(data);
    }
  }
  window.WebSocket = BenchSocket;
  try {
    new PerformanceObserver((l) => { for (const e of l.getEntries()) B.long.push([e.startTime, e.duration]); })
      .observe({ type: "longtask", buffered: true });
  } catch (e) { /* no longtask support */ }
})();
"""


def loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def _procs() -> dict:
    """pid -> (ppid, cpu seconds, cmdline) of every process we can read."""
    tck = os.sysconf("SC_CLK_TCK")
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            st = (d / "stat").read_text()
            f = st[st.rindex(")") + 2:].split()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        out[int(d.name)] = (int(f[1]), (int(f[11]) + int(f[12])) / tck, cmd)
    return out


def _kind(cmd: str, parent_cmd: str) -> str:
    if "chromium" in cmd or "chrome" in cmd:
        for t in ("renderer", "gpu-process", "utility", "zygote"):
            if f"--type={t}" in cmd:
                return f"chromium {t}"
        return "chromium browser"
    if " -m app " in cmd + " ":
        return "server (python -m app)"
    if "python" in cmd and " -m app " in parent_cmd + " ":
        return "server's child (physics process, parser)"
    if "node" in cmd or "playwright" in cmd:
        return "playwright driver"
    return cmd.split(" ")[0].rsplit("/", 1)[-1] or "?"


def cpu_of_tree(root: int) -> dict:
    """pid -> (kind, cpu seconds) of root's descendants."""
    ps = _procs()
    kids: dict[int, list] = {}
    for pid, (pp, _, _) in ps.items():
        kids.setdefault(pp, []).append(pid)
    out, todo = {}, list(kids.get(root, []))
    while todo:
        pid = todo.pop()
        pp, cpu, cmd = ps[pid]
        out[pid] = (_kind(cmd, ps.get(pp, (0, 0, ""))[2]), cpu)
        todo += kids.get(pid, [])
    return out


def cpu_delta(a: dict, b: dict, seconds: float) -> list:
    """[(kind, pid, % of one core)] over the run, busiest first."""
    rows = [(k, pid, 100.0 * (c - a.get(pid, (k, 0.0))[1]) / seconds) for pid, (k, c) in b.items()]
    return sorted((r for r in rows if r[2] >= 0.5), key=lambda r: -r[2])


def watch_states(url: str, token: str, stop, out: list) -> None:
    """A second client in this process (watch role): the arrival of the session's states, to tell
    a gap made at the server (both clients see it) from one made at the page."""
    import asyncio
    import websockets

    async def go():
        async with websockets.connect(url, max_size=2**20, open_timeout=30) as ws:
            await ws.send(json.dumps({"type": "auth", "token": token}))
            while not stop.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.5)
                except asyncio.TimeoutError:
                    continue
                if raw.startswith('{"type":"state"'):
                    a = json.loads(raw)["ack_seq"]
                    out.append((time.time() * 1e3, -1 if a is None else a))
    try:
        asyncio.run(go())
    except Exception as e:   # noqa: BLE001 -- the figure is then missing, said below
        out.append(("error", str(e)))


def pct(a, q) -> float:
    return float(np.percentile(a, q)) if len(a) else float("nan")


def analyse(b: dict) -> dict:
    msgs = b["msgs"]
    states = [(t, a) for t, ty, a in msgs if ty == "state"]
    t_state = np.array([t for t, _ in states])
    acks = np.array([-1 if a is None else a for _, a in states])
    # the first state at or after each command whose ack_seq is at least its seq
    run_max = np.maximum.accumulate(acks) if len(acks) else acks

    def ack_time(seq, t_sent):
        i = int(np.searchsorted(run_max, seq))        # first index with run_max >= seq
        while i < len(states) and t_state[i] < t_sent:
            i += 1
        return t_state[i] if i < len(states) else None

    tap_lat, tap_sent_lat, ramp_lat, unacked = [], [], [], 0
    for seq, t_sent, how, key, t_down, t_ev in b["sent"]:
        ta = ack_time(seq, t_sent)
        if ta is None:
            unacked += 1
            continue
        if how in ("keydown", "keyup") and t_down is not None and t_ev - t_down < HOLD_MS:
            tap_lat.append(ta - t_down)
            tap_sent_lat.append(ta - t_sent)
        else:
            ramp_lat.append(ta - t_sent)        # the held keys' ramp (a timer) and their release
    gaps = np.diff(t_state) if len(t_state) > 1 else np.array([0.0])
    span = (t_state[-1] - t_state[0]) / 1e3 if len(t_state) > 1 else 0.0
    handler_delay = [h - ts for ty, k, ts, h in b["keys"]]
    longs = [d for _, d in b["long"]]
    f = lambda a: {"n": len(a), "p50": pct(a, 50), "p95": pct(a, 95), "p99": pct(a, 99),  # noqa: E731
                   "max": float(max(a)) if len(a) else float("nan")}
    return {"key_to_ack": f(tap_lat), "sent_to_ack": f(tap_sent_lat), "ramp_sent_to_ack": f(ramp_lat),
            "unacked": unacked, "states": len(states), "state_span_s": span,
            "state_hz": len(states) / span if span else 0.0, "gap_max_ms": float(gaps.max()),
            "gaps_over_100ms": int((gaps > 100).sum()), "gaps_over_250ms": int((gaps > 250).sum()),
            "key_handler_delay": f(handler_delay), "long_tasks": len(longs),
            "long_task_max_ms": float(max(longs)) if longs else 0.0,
            "long_task_total_ms": float(sum(longs))}


def steer(page, seconds: float, tap_ms: float, rng: random.Random) -> None:
    rudder, t_end, next_hold = 0, time.monotonic() + seconds, time.monotonic() + 5.0
    while time.monotonic() < t_end:
        if time.monotonic() >= next_hold:
            key = "ArrowLeft" if rudder > 0 else "ArrowRight"
            hold = rng.uniform(0.6, 1.2)
            page.keyboard.down(key)
            time.sleep(hold)
            page.keyboard.up(key)
            rudder = int(round(page.evaluate("window.ACVTrainee.cmd().rudder_deg")))
            next_hold = time.monotonic() + 5.0
        else:
            d = rng.choice((-1, 1))
            if abs(rudder + 5 * d) > 25:
                d = -d
            page.keyboard.press("ArrowRight" if d > 0 else "ArrowLeft", delay=tap_ms)
            rudder += 5 * d
        time.sleep(rng.uniform(0.2, 0.4))


def run(seconds: float, view: str, query: str, tap_ms: float, seed: int = 1, server_args: tuple = ()) -> dict:
    from playwright.sync_api import sync_playwright
    rng = random.Random(seed)
    with tempfile.TemporaryDirectory(prefix="acv-bench-browser-") as tmp, \
            running_server(Path(tmp), viser=True, extra_args=server_args) as srv, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        page.add_init_script(INSTRUMENT)
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        q = f"token={srv.trainee_token}&name=Bench" + (f"&{query}" if query else "")
        page.goto(srv.url(f"/trainee?{q}"))
        page.wait_for_function("document.getElementById('status').textContent === 'connected'", timeout=60000)
        page.wait_for_function("window.ACVTrainee && window.ACVTrainee.last() !== null", timeout=60000)
        if view != "3d":
            page.click({"all": "#v-all", "chart": "#v-chart"}[view])
        if view != "chart":       # the 3D view on and drawing before the measurement starts
            page.frame_locator("#view").locator("canvas").first.wait_for(timeout=90000)
            time.sleep(5.0)
        page.evaluate("() => { const B = window.__bench; B.keys = []; B.sent = []; B.msgs = []; B.long = []; }")
        import threading
        sid = page.evaluate("window.ACVTrainee.session()")
        stop, watched = threading.Event(), []
        watcher = threading.Thread(target=watch_states, args=(srv.ws_url(f"/ws/sessions/{sid}"), srv.trainee_token,
                                                              stop, watched), daemon=True)
        watcher.start()
        import httpx
        health = httpx.get(srv.url("/api/health"), timeout=30).json()
        h0, server_nice = health["loop"], health.get("server_nice")
        load0 = loadavg()
        cpu0 = cpu_of_tree(os.getpid())
        vf0 = viewer_frames(page) if view != "chart" else None
        t0 = time.monotonic()
        steer(page, seconds, tap_ms, rng)
        time.sleep(1.0)                                  # the last acks come in
        wall = time.monotonic() - t0
        cpu = cpu_delta(cpu0, cpu_of_tree(os.getpid()), wall)
        vf1 = viewer_frames(page) if view != "chart" else None
        b = page.evaluate("window.__bench")
        h1 = httpx.get(srv.url("/api/health", ) + f"?last_s={wall:.0f}", timeout=30).json()["loop"]
        stop.set()
        watcher.join(5)
        load1 = loadavg()
        viewer_canvas = page.frame_locator("#view").locator("canvas").count() if view != "chart" else 0
        browser.close()
    r = analyse(b)
    r["viewer_fps"] = (vf1 - vf0) / wall if vf0 is not None and vf1 is not None else None
    r["server_nice"] = server_nice
    r["physics"] = {"policy": h1.get("process_policy"), "nice": h1.get("process_nice"),
                    "overruns": h1.get("overruns", 0) - h0.get("overruns", 0),
                    "skipped": h1.get("skipped", 0) - h0.get("skipped", 0), "lateness_ms": h1.get("lateness_ms")}
    w = np.array([t for t in watched if isinstance(t[0], float)]).reshape(-1, 2)
    gaps = np.diff(w[:, 0]) if len(w) > 2 else np.array([np.nan])
    r["watcher_gap_max_ms"] = float(np.nanmax(gaps))
    r["watcher_gaps_over_100ms"] = int((gaps > 100).sum())
    # the split of sent -> ack: the same acknowledging state at the second client (epoch ms on
    # both sides: the page's performance.timeOrigin + now, the bench's time.time())
    run_max = np.maximum.accumulate(w[:, 1]) if len(w) else np.array([])
    split = []
    for seq, t_sent, how, key, t_down, t_ev in b["sent"]:
        i = int(np.searchsorted(run_max, seq))
        if i < len(w):
            split.append(w[i, 0] - (b["origin"] + t_sent))
    r["sent_to_ack_at_2nd_client"] = {"n": len(split), "p50": pct(split, 50), "p95": pct(split, 95), "p99": pct(split, 99)}
    r.update(server_args=" ".join(server_args), view=view, query=query, tap_ms=tap_ms, seconds=seconds, wall_s=wall, load_before=load0,
             load_after=load1, page_errors=errors, viewer_canvases=viewer_canvas,
             cpu=[{"kind": k, "pid": pid, "cpu_pct": round(c, 1)} for k, pid, c in cpu])
    return r


def viewer_frames(page) -> int | None:
    """Animation frames the 3D viewer has drawn (static/viewer-frames.js counts them)."""
    for f in page.frames:
        if "/viewer?" in f.url:
            try:
                return f.evaluate("window.__viewerFrames ? window.__viewerFrames.frames : null")
            except Exception:      # noqa: BLE001 - a frame going away
                return None
    return None


def verdict(r: dict) -> str:
    k = r["key_to_ack"]
    ok = k["p95"] < GOALS["p95_ms"] and k["p99"] < GOALS["p99_ms"] and r["gap_max_ms"] <= GOALS["gap_ms"]
    return "goals met" if ok else "goals NOT met"


def markdown(results: list[dict]) -> str:
    rows = ["| variant | view | server args | page query | taps | key->ack p50 / p95 / p99 / max [ms] "
            "| sent->ack p50 / p95 / p99 [ms] (at the 2nd client) | max state gap [ms] (2nd client) | gaps > 100 ms | states/s | viewer frames/s "
            "| page long tasks (max) [ms] | CPU: GPU process / viewer / page / server / physics [% core] "
            "| load before -> after | |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        k, s, w2 = r["key_to_ack"], r["sent_to_ack"], r["sent_to_ack_at_2nd_client"]
        cpu = {}
        renderers = sorted((c for c in r["cpu"] if c["kind"] == "chromium renderer"), key=lambda c: -c["cpu_pct"])
        for c in r["cpu"]:
            cpu.setdefault(c["kind"], c["cpu_pct"])
        viewer = renderers[0]["cpu_pct"] if renderers and r["view"] != "chart" else 0.0
        pagecpu = renderers[1]["cpu_pct"] if len(renderers) > 1 and r["view"] != "chart" else (
            renderers[0]["cpu_pct"] if renderers else 0.0)
        child = cpu.get("server's child (physics process, parser)", 0)
        cpus = (f"{cpu.get('chromium gpu-process', 0):.0f} / {viewer:.0f} / {pagecpu:.0f} / "
                f"{cpu.get('server (python -m app)', 0):.0f} / {child:.0f}")
        rows.append(f"| {r['label']} | {r['view']} | {r['server_args'] or '-'} | {r['query'] or '-'} | {k['n']} | "
                    f"{k['p50']:.0f} / {k['p95']:.0f} / {k['p99']:.0f} / {k['max']:.0f} | "
                    f"{s['p50']:.0f} / {s['p95']:.0f} / {s['p99']:.0f} ({w2['p50']:.0f} / {w2['p95']:.0f} / {w2['p99']:.0f}) | {r['gap_max_ms']:.0f} ({r['watcher_gap_max_ms']:.0f}) | "
                    f"{r['gaps_over_100ms']} | {r['state_hz']:.1f} | "
                    f"{'-' if r.get('viewer_fps') is None else format(r['viewer_fps'], '.1f')} | {r['long_tasks']} ({r['long_task_max_ms']:.0f}) | {cpus} | "
                    f"{r['load_before']} -> {r['load_after']} | {verdict(r)} |")
    return "\n".join(rows)


def report(r: dict) -> None:
    k, s = r["key_to_ack"], r["sent_to_ack"]
    print(f"[{r['label']}] view {r['view']}, server args '{r['server_args']}', page query '{r['query']}': "
          f"{k['n']} taps ({r['unacked']} commands never acknowledged)")
    print(f"  key press -> ack  p50 {k['p50']:.0f}  p95 {k['p95']:.0f}  p99 {k['p99']:.0f}  max {k['max']:.0f} ms")
    print(f"  sent -> ack       p50 {s['p50']:.0f}  p95 {s['p95']:.0f}  p99 {s['p99']:.0f}  max {s['max']:.0f} ms")
    h = r["key_handler_delay"]
    print(f"  key handler delay p50 {h['p50']:.1f}  p99 {h['p99']:.1f}  max {h['max']:.1f} ms")
    print(f"  states {r['states']} in {r['state_span_s']:.1f} s ({r['state_hz']:.1f}/s), max gap {r['gap_max_ms']:.0f} ms, "
          f"{r['gaps_over_100ms']} gaps > 100 ms, {r['gaps_over_250ms']} > 250 ms")
    print(f"  the same states at a second client in the bench process: max gap {r['watcher_gap_max_ms']:.0f} ms, "
          f"{r['watcher_gaps_over_100ms']} gaps > 100 ms")
    w = r["sent_to_ack_at_2nd_client"]
    print(f"  sent (page) -> ack at the 2nd client p50 {w['p50']:.0f}  p95 {w['p95']:.0f}  p99 {w['p99']:.0f} ms "
          f"(the rest of sent -> ack is the way back into the page)")
    if r.get("viewer_fps") is not None:
        print(f"  the 3D viewer drew {r['viewer_fps']:.1f} frames/s")
    print(f"  server niceness {r['server_nice']}; physics process: {r['physics']}")
    print(f"  page long tasks {r['long_tasks']} (max {r['long_task_max_ms']:.0f} ms, total {r['long_task_total_ms']:.0f} ms)")
    print("  CPU over the run (% of one core): " + ", ".join(f"{c['kind']} {c['pid']} {c['cpu_pct']:.0f}" for c in r["cpu"]))
    print(f"  load {r['load_before']} -> {r['load_after']}; page errors {r['page_errors']}; {verdict(r)}", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--view", choices=("3d", "all", "chart"), default="3d")
    ap.add_argument("--query", default="", help="more query parameters of the trainee page, e.g. isolate=0")
    ap.add_argument("--tap-ms", type=float, default=80.0, help="how long each tap holds its key [ms]")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--server-args", default="", help="more arguments of python -m app, e.g. '--server-nice 0'")
    ap.add_argument("--variant", action="append", default=[], metavar="LABEL|SERVER ARGS|QUERY|VIEW",
                    help="run these in turn instead (repeatable; empty parts take the options above), "
                         "e.g. 'before|--server-nice 0||' 'after|||'")
    ap.add_argument("--repeat", type=int, default=1, help="run the variants this many times, interleaved")
    ap.add_argument("--record", metavar="NAME", help="write the figures to docs/benchmarks.md, section NAME")
    ap.add_argument("--note", default="", help="a paragraph recorded with the figures")
    ap.add_argument("--json", action="store_true", help="print the whole result as JSON")
    a = ap.parse_args(argv)
    variants = []
    for v in a.variant or ["|||"]:
        label, sargs, query, view = (v.split("|") + ["", "", "", ""])[:4]
        variants.append((label or "run", sargs or a.server_args, query or a.query, view or a.view))
    print(f"nproc {os.cpu_count()}, load {loadavg()}", flush=True)
    results = []
    for _ in range(a.repeat):
        for label, sargs, query, view in variants:
            r = run(a.seconds, view, query, a.tap_ms, a.seed, tuple(sargs.split()))
            r["label"] = label
            results.append(r)
            if a.json:
                print(json.dumps(r, indent=1))
            report(r)
    if a.record:
        from bench._record import record
        body = markdown(results)
        body += (f"\n\nGoals (issue 12): key press -> ack p95 < {GOALS['p95_ms']:.0f} ms, p99 < {GOALS['p99_ms']:.0f} ms; "
                 f"no state-frame gap over {GOALS['gap_ms']:.0f} ms. {a.seconds:.0f} s of steering per row (taps held "
                 f"{a.tap_ms:.0f} ms); nproc {os.cpu_count()}; load average (1, 5, 15 min) from /proc/loadavg, as "
                 f"`uptime` shows it, at the start and the end of each row. 'sent->ack': from the command leaving the "
                 f"page to its acknowledging state at the page; '2nd client': the largest gap between the same states "
                 f"at a WebSocket client in the bench process.")
        if a.note:
            body += "\n\n" + a.note
        cmd = "python bench/bench_browser_latency.py " + " ".join(f"'{x}'" if " " in x or "|" in x else x
                                                               for x in (argv or sys.argv[1:]))
        record(a.record, body, cmd)
    return 0


if __name__ == "__main__":
    sys.exit(main())
