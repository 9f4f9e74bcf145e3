// The 3D viewer's frame-rate cap and quality (app/training/viewer.py says why). Loaded before
// viser's client in /viewer.
// - ?fps=N (1-60) is the most frames a second the viewer draws. Without it: 30 with a GPU, 5
//   when WebGL renders in software (SwiftShader, llvmpipe: classroom PCs without a GPU), where a
//   frame costs the GPU process about 0.1-0.25 s of CPU (docs/benchmarks.md, browser-latency).
// - In software rendering, and unless the page asked for one (viser's ?fixedDpr=), the viewer
//   draws at half the pixel ratio (a quarter of the pixels; viser reads fixedDpr at its start).
// requestAnimationFrame callbacks are collected; every real animation frame is answered (so that
// Chromium's compositor never waits on this frame), but the callbacks run only when 1/N s has
// passed since they last ran. cancelAnimationFrame still cancels. Nothing else is touched.
(() => {
  const P = new URLSearchParams(location.search);
  const SOFTWARE = { fps: 5, dpr: "0.5" }, HARDWARE_FPS = 30;

  function rendererName() {
    try {
      const gl = document.createElement("canvas").getContext("webgl");
      if (!gl) return "";
      const ext = gl.getExtension("WEBGL_debug_renderer_info");
      const name = String(gl.getParameter(ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
      const lose = gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();
      return name;
    } catch (e) { return ""; }
  }
  const renderer = rendererName();
  const software = /swiftshader|llvmpipe|softpipe|software/i.test(renderer);
  const q = Number(P.get("fps"));
  const fps = P.has("fps") && Number.isFinite(q) && q >= 1 ? Math.min(60, q) : software ? SOFTWARE.fps : HARDWARE_FPS;
  if (software && !P.has("fixedDpr")) {
    P.set("fixedDpr", SOFTWARE.dpr);
    history.replaceState(history.state, "", `${location.pathname}?${P}${location.hash}`);
  }

  const interval = 1000 / fps;
  const realRaf = window.requestAnimationFrame.bind(window);
  let pending = new Map();
  let nextId = 1, armed = false, lastRun = -Infinity;
  // For tests and the bench: the cap, the renderer, and how many animation frames ran callbacks.
  const stats = window.__viewerFrames = { fps, software, renderer, dpr: P.get("fixedDpr"), frames: 0 };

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
})();
