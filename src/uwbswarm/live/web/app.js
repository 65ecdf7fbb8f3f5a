// uwbswarm live view: draws anchors and UAV fixes (top and side views, 95 % ellipses, trails) and a table.
// Live data come over the /ws WebSocket; playback uses /api/history or a fixes file (newline-delimited JSON).
"use strict";

const W = 600, H = 420, PAD = 36;
const CHI2_95_2D = 2.4477;        // sqrt of the 95 % quantile of chi-square with 2 degrees of freedom
const TRAIL_S = 10.0;              // seconds of trail behind each UAV
const TRAIL_MAX = 400;             // points kept per UAV in live mode
const SVGNS = "http://www.w3.org/2000/svg";

const state = {
  mode: "live",                    // "live" or "playback"
  anchors: null,                   // {ids: [...], positions: [[x,y,z], ...]}
  latest: new Map(),               // tag -> fix record (live)
  trails: new Map(),               // tag -> [[t, x, y, z], ...] (live)
  seq: null, t: null, latency: null,
  link: "connecting",
  dirty: true, staticDirty: true,
  bounds: null,
  playback: null,                  // {tags: Map(tag -> {t: [], recs: []}), t0, t1, anchors}
  playing: false,
};

const views = [
  {svg: document.getElementById("top"), a: 0, b: 1, names: ["x", "y"], cov: [0, 1, 3]},
  {svg: document.getElementById("side"), a: 0, b: 2, names: ["x", "z"], cov: [0, 2, 5]},
];

// Ten well-separated colours (the Tableau 10 palette) for the first UAVs, then golden-angle hues.
const PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
  "#bcbd22", "#17becf"];
function colour(tag) {
  return tag >= 0 && tag < PALETTE.length ? PALETTE[tag] : `hsl(${(tag * 137.508) % 360}, 65%, 40%)`;
}
function fmt(v, d) { return v === null || v === undefined || !isFinite(v) ? "–" : v.toFixed(d); }

function niceStep(span) {
  const raw = span / 8, p = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

function computeBounds(points) {
  let lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (const p of points) for (let i = 0; i < 3; i++) {
    if (p[i] === null || !isFinite(p[i])) continue;
    lo[i] = Math.min(lo[i], p[i]); hi[i] = Math.max(hi[i], p[i]);
  }
  for (let i = 0; i < 3; i++) {
    if (!isFinite(lo[i])) { lo[i] = 0; hi[i] = 1; }
    const m = Math.max(1.0, 0.08 * (hi[i] - lo[i]));
    lo[i] -= m; hi[i] += m;
  }
  return {lo, hi};
}

function mapper(view) {
  const b = state.bounds, a = view.a, c = view.b;
  const s = Math.min((W - 2 * PAD) / (b.hi[a] - b.lo[a]), (H - 2 * PAD) / (b.hi[c] - b.lo[c]));
  const ox = PAD + ((W - 2 * PAD) - s * (b.hi[a] - b.lo[a])) / 2;
  const oy = H - PAD - ((H - 2 * PAD) - s * (b.hi[c] - b.lo[c])) / 2;
  return {s, x: (v) => ox + (v - b.lo[a]) * s, y: (w) => oy - (w - b.lo[c]) * s};
}

function ensureBounds(extra) {
  const pts = state.anchors ? state.anchors.positions.slice() : [];
  if (pts.length < 2) for (const p of extra) pts.push(p);
  const nb = computeBounds(pts.length ? pts : [[0, 0, 0], [1, 1, 1]]);
  if (!state.bounds || nb.lo.some((v, i) => v !== state.bounds.lo[i]) ||
      nb.hi.some((v, i) => v !== state.bounds.hi[i])) {
    state.bounds = nb; state.staticDirty = true;
  }
}

function drawStatic(view) {
  const m = mapper(view), b = state.bounds, a = view.a, c = view.b;
  let html = "";
  for (const [axis, px] of [[a, true], [c, false]]) {
    const step = niceStep(Math.max(b.hi[a] - b.lo[a], b.hi[c] - b.lo[c]));
    for (let v = Math.ceil(b.lo[axis] / step) * step; v <= b.hi[axis]; v += step) {
      if (px) {
        const x = m.x(v);
        html += `<line class="grid" x1="${x}" y1="${m.y(b.lo[c])}" x2="${x}" y2="${m.y(b.hi[c])}"/>`;
        html += `<text class="axis" x="${x}" y="${H - 8}" text-anchor="middle">${+v.toFixed(2)}</text>`;
      } else {
        const y = m.y(v);
        html += `<line class="grid" x1="${m.x(b.lo[a])}" y1="${y}" x2="${m.x(b.hi[a])}" y2="${y}"/>`;
        html += `<text class="axis" x="6" y="${y + 4}">${+v.toFixed(2)}</text>`;
      }
    }
  }
  html += `<text class="axis" x="${W - PAD}" y="${H - 22}" text-anchor="end">${view.names[0]} m</text>`;
  html += `<text class="axis" x="${PAD}" y="16">${view.names[1]} m</text>`;
  if (state.anchors) {
    // Anchors stacked in this projection (a ground anchor below a mast-top one) share one label.
    const spots = new Map();
    state.anchors.positions.forEach((p, i) => {
      const x = m.x(p[a]), y = m.y(p[c]), key = `${Math.round(x)},${Math.round(y)}`;
      if (!spots.has(key)) spots.set(key, {x, y, ids: []});
      spots.get(key).ids.push("A" + state.anchors.ids[i]);
    });
    for (const {x, y, ids} of spots.values()) {
      html += `<polygon class="anchor" points="${x},${y - 8} ${x - 7},${y + 5} ${x + 7},${y + 5}"/>`;
      html += `<text class="anchorlabel" x="${x + 9}" y="${y - 6}">${ids.join("/")}</text>`;
    }
  }
  html += `<g class="dynamic"></g>`;
  view.svg.innerHTML = html;
}

function ellipse(m, rec, view, scale) {
  if (!rec.cov) return "";
  const [ia, ib, ic] = view.cov, a = rec.cov[ia], b = rec.cov[ib], c = rec.cov[ic];
  if ([a, b, c].some((v) => v === null || !isFinite(v))) return "";
  // Eigen-decomposition of the 2x2 covariance [[a, b], [b, c]] in closed form.
  const mid = (a + c) / 2, rad = Math.sqrt(((a - c) / 2) ** 2 + b * b);
  const l1 = Math.max(mid + rad, 0), l2 = Math.max(mid - rad, 0);
  const theta = 0.5 * Math.atan2(2 * b, a - c) * 180 / Math.PI;
  const rx = CHI2_95_2D * Math.sqrt(l1) * scale * m.s, ry = CHI2_95_2D * Math.sqrt(l2) * scale * m.s;
  const p = [rec.x, rec.y, rec.z], x = m.x(p[view.a]), y = m.y(p[view.b]);
  return `<ellipse class="ellipse" cx="${x}" cy="${y}" rx="${Math.max(rx, 0.5)}" ry="${Math.max(ry, 0.5)}" ` +
    `transform="rotate(${-theta} ${x} ${y})" fill="${colour(rec.tag)}" stroke="${colour(rec.tag)}"/>`;
}

function current() {
  // The fixes and trails to draw: live state, or the playback state at the slider's time.
  if (state.mode === "live") return {fixes: [...state.latest.values()], trails: state.trails};
  const pb = state.playback, T = parseFloat(document.getElementById("slider").value);
  const fixes = [], trails = new Map();
  for (const [tag, series] of pb.tags) {
    let lo = 0, hi = series.t.length - 1, i = -1;
    while (lo <= hi) { const mid = (lo + hi) >> 1; if (series.t[mid] <= T) { i = mid; lo = mid + 1; } else hi = mid - 1; }
    if (i < 0) continue;
    fixes.push(series.recs[i]);
    const trail = [];
    for (let j = i; j >= 0 && series.t[j] >= T - TRAIL_S; j -= 1) {
      const r = series.recs[j]; trail.push([r.t, r.x, r.y, r.z]);
    }
    trails.set(tag, trail.reverse());
  }
  fixes.sort((p, q) => p.tag - q.tag);
  return {fixes, trails};
}

function render() {
  if (!state.dirty && !state.staticDirty) return;
  const {fixes, trails} = current();
  ensureBounds(fixes.map((r) => [r.x, r.y, r.z]));
  if (state.staticDirty) { views.forEach(drawStatic); state.staticDirty = false; }
  const scale = parseFloat(document.getElementById("scale").value);
  for (const view of views) {
    const m = mapper(view);
    let html = "";
    for (const [tag, trail] of trails) {
      if (trail.length < 2) continue;
      const pts = trail.filter((p) => p[1] !== null).map((p) => {
        const q = [p[1], p[2], p[3]]; return `${m.x(q[view.a]).toFixed(1)},${m.y(q[view.b]).toFixed(1)}`;
      });
      html += `<polyline class="trail" stroke="${colour(tag)}" points="${pts.join(" ")}"/>`;
    }
    for (const rec of fixes) {
      if (rec.x === null) continue;
      html += ellipse(m, rec, view, scale);
    }
    for (const rec of fixes) {
      if (rec.x === null) continue;
      const p = [rec.x, rec.y, rec.z], x = m.x(p[view.a]), y = m.y(p[view.b]);
      html += `<circle class="uav" data-tag="${rec.tag}" data-seq="${rec.seq}" data-x="${rec.x}" ` +
        `data-y="${rec.y}" data-z="${rec.z}" cx="${x.toFixed(2)}" cy="${y.toFixed(2)}" r="5.5" fill="${colour(rec.tag)}"/>`;
      html += `<text class="uavlabel" x="${x + 7}" y="${y + 4}" fill="${colour(rec.tag)}">T${rec.tag}</text>`;
    }
    view.svg.querySelector("g.dynamic").innerHTML = html;
  }
  renderTable(fixes);
  const last = fixes.reduce((acc, r) => (acc === null || r.seq > acc.seq ? r : acc), null);
  document.getElementById("count").textContent = fixes.length;
  if (last) {
    document.getElementById("seq").textContent = last.seq;
    document.getElementById("time").textContent = fmt(last.t, 2);
    document.getElementById("latency").textContent = fmt(last.latency_ms, 2);
  }
  state.dirty = false;
}

function renderTable(fixes) {
  const rows = fixes.map((r) =>
    `<tr data-tag="${r.tag}" data-seq="${r.seq}"><td><span class="swatch" style="background:${colour(r.tag)}"></span>T${r.tag}</td>` +
    `<td class="x">${fmt(r.x, 3)}</td><td class="y">${fmt(r.y, 3)}</td><td class="z">${fmt(r.z, 3)}</td>` +
    `<td>${fmt(r.sigma[0], 3)}</td><td>${fmt(r.sigma[1], 3)}</td><td>${fmt(r.sigma[2], 3)}</td>` +
    `<td>${r.n_used}</td><td>${fmt(r.rate_hz, 1)}</td><td class="status">${r.status}</td><td>${r.seq}</td></tr>`);
  document.querySelector("#table tbody").innerHTML = rows.join("");
}

function setLink(record) {
  if (record.state !== "recorded") state.liveLink = record.state;
  state.link = record.state;
  const el = document.getElementById("link");
  el.textContent = record.state + (record.message ? ` (${record.message})` : "");
  el.className = "badge " + record.state;
}

function setAnchors(record) {
  state.anchors = {ids: record.ids, positions: record.positions};
  state.bounds = null; state.staticDirty = true; state.dirty = true;
}

function onBatch(msg) {
  for (const r of msg.fixes) {
    state.latest.set(r.tag, r);
    let trail = state.trails.get(r.tag);
    if (!trail) { trail = []; state.trails.set(r.tag, trail); }
    trail.push([r.t, r.x, r.y, r.z]);
    while (trail.length > TRAIL_MAX || (trail.length && trail[0][0] < r.t - TRAIL_S)) trail.shift();
  }
  if (state.mode === "live") state.dirty = true;
}

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "batch") onBatch(msg);
    else if (msg.type === "status") { if (state.mode === "live") setLink(msg); else state.liveLink = msg.state; }
    else if (msg.type === "anchors") setAnchors(msg);
  };
  ws.onclose = () => { if (state.link !== "ended") setLink({state: "disconnected", message: "web view"}); setTimeout(connect, 1000); };
}

function enterPlayback(records, anchors) {
  const tags = new Map();
  let t0 = Infinity, t1 = -Infinity;
  for (const r of records) {
    if (r.type === "anchors") { anchors = r; continue; }
    if (r.type !== "fix") continue;
    if (!tags.has(r.tag)) tags.set(r.tag, {t: [], recs: []});
    const s = tags.get(r.tag); s.t.push(r.t); s.recs.push(r);
    t0 = Math.min(t0, r.t); t1 = Math.max(t1, r.t);
  }
  for (const s of tags.values()) {
    const order = s.t.map((_, i) => i).sort((i, j) => s.t[i] - s.t[j]);
    s.t = order.map((i) => s.t[i]); s.recs = order.map((i) => s.recs[i]);
  }
  if (anchors) setAnchors(anchors);
  state.playback = {tags, t0, t1};
  state.mode = "playback";
  setLink({state: "recorded", message: `${records.filter((r) => r.type === "fix").length} fixes`});
  document.getElementById("mode").textContent = "playback";
  const slider = document.getElementById("slider");
  slider.min = isFinite(t0) ? t0 : 0; slider.max = isFinite(t1) ? t1 : 0; slider.value = slider.max;
  slider.disabled = false; document.getElementById("play").disabled = false;
  document.getElementById("golive").hidden = false;
  updateSliderLabel();
  state.bounds = null; state.dirty = true;
}

function updateSliderLabel() {
  const s = document.getElementById("slider");
  document.getElementById("slidertime").textContent = `${fmt(parseFloat(s.value), 2)} / ${fmt(parseFloat(s.max), 2)} s`;
}

function parseNdjson(text) {
  return text.split("\n").filter((l) => l.trim()).map((l) => JSON.parse(l));
}

let lastTick = null;
function tick(now) {
  if (state.mode === "playback" && state.playing) {
    const s = document.getElementById("slider");
    const dt = lastTick === null ? 0 : (now - lastTick) / 1000;
    const v = Math.min(parseFloat(s.value) + dt, parseFloat(s.max));
    s.value = v; updateSliderLabel(); state.dirty = true;
    if (v >= parseFloat(s.max)) { state.playing = false; document.getElementById("play").textContent = "Play"; }
  }
  lastTick = now;
  render();
}

document.getElementById("slider").addEventListener("input", () => { updateSliderLabel(); state.dirty = true; });
document.getElementById("scale").addEventListener("change", () => { state.dirty = true; });
document.getElementById("play").addEventListener("click", () => {
  const s = document.getElementById("slider");
  if (!state.playing && parseFloat(s.value) >= parseFloat(s.max)) s.value = s.min;
  state.playing = !state.playing;
  document.getElementById("play").textContent = state.playing ? "Pause" : "Play";
});
document.getElementById("review").addEventListener("click", async () => {
  const res = await fetch("/api/history");
  const body = await res.json();
  enterPlayback(body.fixes, body.anchors);
});
document.getElementById("golive").addEventListener("click", () => {
  state.mode = "live"; state.playing = false; state.dirty = true; state.bounds = null;
  document.getElementById("mode").textContent = "live";
  document.getElementById("golive").hidden = true;
  document.getElementById("slider").disabled = true; document.getElementById("play").disabled = true;
  setLink({state: state.liveLink || "connecting", message: ""});
});
document.getElementById("file").addEventListener("change", async (ev) => {
  const file = ev.target.files[0];
  if (file) enterPlayback(parseNdjson(await file.text()), null);
});

async function start() {
  const res = await fetch("/api/state");
  const st = await res.json();
  if (st.anchors) setAnchors(st.anchors);
  if (st.status) setLink(st.status);
  for (const r of st.latest) state.latest.set(r.tag, r);
  if (st.mode === "playback") {
    const hist = await (await fetch("/api/history")).json();
    document.getElementById("review").hidden = true;
    document.getElementById("golive").hidden = true;
    enterPlayback(hist.fixes, hist.anchors);
    document.getElementById("golive").hidden = true;
  } else {
    connect();
  }
  // A timer rather than requestAnimationFrame: it keeps drawing in background and headless tabs.
  setInterval(() => tick(performance.now()), 50);
}

start();
