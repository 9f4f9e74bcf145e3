// Shared helpers of the pages (plain JS, no third-party code).
"use strict";

const ACV = (() => {
  const params = new URLSearchParams(location.search);

  async function api(path, { method = "GET", body, token } = {}) {
    const headers = {};
    if (token) headers["Authorization"] = "Bearer " + token;
    if (body !== undefined) headers["Content-Type"] = "application/json";
    const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
    let data = null;
    const text = await r.text();
    try { data = text ? JSON.parse(text) : null; } catch (e) { data = { detail: text }; }
    if (!r.ok) {
      const detail = data && data.detail ? data.detail : r.statusText;
      const err = new Error(`${method} ${path}: ${r.status} ${typeof detail === "string" ? detail : JSON.stringify(detail)}`);
      err.status = r.status;
      throw err;
    }
    return data;
  }

  // The 3D view's address: /viewer of this app (viser's client behind a frame-rate cap,
  // app/training/viewer.py) connected to the viser server's socket. It is loaded from the other
  // name of this host (127.0.0.1 <-> localhost), another site, so that Chromium renders it in a
  // process of its own and its slow software rendering cannot hold up the page's keys, socket and
  // gauges (a key after a click in a same-process view was not acknowledged within 20 s on a
  // loaded 2-core machine: tests/test_app_bridge_browser.py). The page's query may set
  // ?isolate=0 (same site, same process: headless Chromium with software WebGL composites a
  // cross-site viewer washed out in screenshots, so the colour tests use it), ?viewfps=N (the
  // viewer's most frames a second, default 15) and ?viewdpr=X (its pixel ratio, viser's fixedDpr).
  function viewerUrl(viserPort, { follow = null, view = null } = {}) {
    const host = location.hostname;
    const isolate = params.get("isolate") !== "0";
    const alt = !isolate ? host : host === "127.0.0.1" ? "localhost" : host === "localhost" ? "127.0.0.1" : host;
    const wsProto = location.protocol === "https:" ? "wss" : "ws";
    const q = [];
    if (follow) q.push(`follow=${encodeURIComponent(follow)}`);
    if (view) q.push(`view=${encodeURIComponent(view)}`);
    const ws = `${wsProto}://${alt}:${viserPort}/` + (q.length ? "?" + q.join("&") : "");
    const port = location.port ? ":" + location.port : "";
    let url = `${location.protocol}//${alt}${port}/viewer?websocket=${encodeURIComponent(ws)}`;
    for (const [mine, theirs] of [["viewfps", "fps"], ["viewdpr", "fixedDpr"]]) {
      const v = params.get(mine);
      if (v) url += `&${theirs}=${encodeURIComponent(v)}`;
    }
    return url;
  }

  function wsUrl(path) {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    return `${proto}://${location.host}${path}`;
  }

  // A number to `digits` decimals; "–" when there is none; never "-0" (a value that rounds to 0).
  function fmt(v, digits = 1) {
    if (!(typeof v === "number" && isFinite(v))) return "–";
    const s = v.toFixed(digits);
    return /^-0(\.0*)?$/.test(s) ? s.slice(1) : s;
  }
  // An angle as a direction, 000-359 (rounded to the degree; 359.6 reads 000).
  function deg360(v) {
    if (!(typeof v === "number" && isFinite(v))) return "–";
    return String(((Math.round(v) % 360) + 360) % 360).padStart(3, "0");
  }
  // A signed number: "+3.0", "-3.0", and "0.0" for what rounds to 0.
  function signed(v, digits = 1) {
    const s = fmt(v, digits);
    return (typeof v === "number" && isFinite(v) && Number(s) > 0 ? "+" : "") + s;
  }

  function el(tag, attrs = {}, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
      else if (k === "class") e.className = v;
      else e.setAttribute(k, v);
    }
    for (const c of children) e.append(c);
    return e;
  }

  return { params, api, viewerUrl, wsUrl, fmt, deg360, signed, el };
})();
