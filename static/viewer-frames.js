// The 3D viewer's frame-rate cap (app/training/viewer.py says why). Loaded before viser's client
// in /viewer; ?fps=N (1-60, default 15) is the most frames a second the viewer draws.
// requestAnimationFrame callbacks are collected and run together in one real animation frame at
// most every 1/N s; cancelAnimationFrame still cancels. Nothing else of the page is touched.
(() => {
  const q = Number(new URLSearchParams(location.search).get("fps"));
  const fps = Number.isFinite(q) && q >= 1 ? Math.min(60, q) : 15;
  const interval = 1000 / fps;
  const realRaf = window.requestAnimationFrame.bind(window);
  let pending = new Map(), stats;
  let nextId = 1, armed = false, lastRun = -Infinity;

  // Every real animation frame is answered (so that Chromium's compositor never waits for this
  // frame), but the callbacks run only when 1/N s has passed since they last ran.
  function tick(ts) {
    armed = false;
    if (performance.now() - lastRun < interval - 2) { arm(); return; }
    lastRun = performance.now();
    const due = pending;
    pending = new Map();
    if (due.size) stats.frames++;
    for (const cb of due.values()) {
      try { cb(ts); } catch (e) { setTimeout(() => { throw e; }); }
    }
  }
  function arm() {
    if (armed || !pending.size) return;
    armed = true;
    realRaf(tick);
  }
  window.requestAnimationFrame = (cb) => { const id = nextId++; pending.set(id, cb); arm(); return id; };
  window.cancelAnimationFrame = (id) => { pending.delete(id); };
  // For tests and the bench: the cap, and how many animation frames ran callbacks.
  stats = window.__viewerFrames = { fps, frames: 0 };
})();
