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

  function viewerUrl(viserPort, follow) {
    const host = location.hostname;
    const wsProto = location.protocol === "https:" ? "wss" : "ws";
    let ws = `${wsProto}://${host}:${viserPort}/`;
    if (follow) ws += `?follow=${encodeURIComponent(follow)}`;
    return `${location.protocol}//${host}:${viserPort}/?websocket=${encodeURIComponent(ws)}`;
  }

  function wsUrl(path) {
    const proto = location.protocol === "https:" ? "wss" : "ws";
    return `${proto}://${location.host}${path}`;
  }

  function fmt(v, digits = 1) {
    return (typeof v === "number" && isFinite(v)) ? v.toFixed(digits) : "–";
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

  return { params, api, viewerUrl, wsUrl, fmt, el };
})();
