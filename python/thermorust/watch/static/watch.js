// thermorust watch: the live page. Polls the watcher's JSON API, draws with plotly.js (served by
// the watcher from the plotly Python package). The only request that changes anything is the stop.
"use strict";

const CFG = JSON.parse(document.getElementById("config").textContent);
const POLL_MS = 500; // a stored sample shows within one poll plus the draw
const IDLE_POLL_MS = 2000; // after the run has ended (a newer run is still picked up)
const RESYNC_AFTER = 1500; // appended raw points before the overview is downsampled again
const PALETTE = [
  "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
  "#bcbd22", "#17becf", "#393b79", "#ad494a", "#637939", "#8c6d31", "#7b4173",
];
// inferno-like: dark cold sheet, bright hot sheet
const HEAT = [[0, "#000004"], [0.2, "#320a5e"], [0.4, "#781c6d"], [0.6, "#bc3754"], [0.8, "#ed6925"], [0.9, "#fbb61a"], [1, "#fcffa4"]];
const W = (window.__watch = {
  runId: null, version: null, chartK: -1, shownK: -1, shownAt: {}, firstDrawMs: null,
  polls: 0, errors: 0, zoomed: false, appended: 0, snapshotKey: null, sheetKind: null, status: null,
});
let token = CFG.token || new URLSearchParams(location.hash.slice(1)).get("token");
let nZones = 0;
let nHeaters = 0;
let syncing = false;
const $ = (id) => document.getElementById(id);
const color = (i) => PALETTE[i % PALETTE.length];

async function getJSON(url) {
  const r = await fetch(url, { cache: "no-store" });
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
  return r.json();
}

function fmtDuration(s) {
  if (s === null || s === undefined) return "–";
  s = Math.max(0, Math.round(s));
  const h = Math.floor(s / 3600), m = Math.floor((s % 3600) / 60), sec = s % 60;
  const mm = String(m).padStart(2, "0"), ss = String(sec).padStart(2, "0");
  return h ? `${h}:${mm}:${ss}` : `${m}:${ss}`;
}
const fmt = (v, d = 1) => (v === null || v === undefined ? "–" : Number(v).toFixed(d));

const baseLayout = (ytitle) => ({
  margin: { l: 52, r: 8, t: 6, b: 34 },
  xaxis: { title: { text: "run time [s]", standoff: 4 }, zeroline: false },
  yaxis: { title: { text: ytitle }, zeroline: false },
  legend: { orientation: "v", font: { size: 10 }, tracegroupgap: 0 },
  uirevision: "keep",
  showlegend: true,
  hovermode: "x",
});
const PLOT_CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["select2d", "lasso2d"] };

function tempTraces(s) {
  const out = s.temps.map((p, z) => ({
    x: p.x, y: p.y, type: "scatter", mode: "lines", name: `Z${z + 1}`, legendgroup: `z${z}`,
    line: { color: color(z), width: 1.5 },
  }));
  s.refs.forEach((p, z) => out.push({
    x: p.x, y: p.y, type: "scatter", mode: "lines", name: `ref ${z + 1}`, legendgroup: `z${z}`, showlegend: false,
    line: { color: color(z), width: 1, dash: "dot" }, hoverinfo: "skip",
  }));
  return out;
}

function powerTraces(s) {
  return s.powers.map((p, h) => ({
    x: p.x, y: p.y, type: "scatter", mode: "lines", name: `H${h + 1}`, line: { color: color(h), width: 1.2, shape: "hv" },
  }));
}

async function loadSeries(range) {
  const q = range ? `?t0=${range[0]}&t1=${range[1]}` : "";
  const s = await getJSON(`/api/series${q}`);
  nZones = s.temps.length;
  nHeaters = s.powers.length;
  const lt = baseLayout("°C");
  const lp = baseLayout("W");
  lp.yaxis.range = [-10, 520];
  if (range) {
    lt.xaxis.range = range;
    lp.xaxis.range = range;
  }
  await Plotly.react("temp-plot", tempTraces(s), lt, PLOT_CONFIG);
  await Plotly.react("power-plot", powerTraces(s), lp, PLOT_CONFIG);
  $("res-temps").textContent = s.full_resolution ? "· full resolution" : `· ${s.n_samples} samples, min/max per bucket`;
  if (!range) {
    W.chartK = s.k_last;
    W.appended = 0;
  }
  return s;
}

function extendCharts(nw) {
  const n = nw.k.length;
  if (!n) return;
  const xs = (m) => Array.from({ length: m }, () => nw.t);
  Plotly.extendTraces("temp-plot", { x: xs(2 * nZones), y: nw.temps.concat(nw.refs) }, [...Array(2 * nZones).keys()]);
  Plotly.extendTraces("power-plot", { x: xs(nHeaters), y: nw.powers }, [...Array(nHeaters).keys()]);
  W.chartK = nw.k[n - 1];
  W.appended += n;
}

function onZoom(src, other, ev) {
  if (syncing) return;
  let range = null;
  if (ev["xaxis.range[0]"] !== undefined) range = [ev["xaxis.range[0]"], ev["xaxis.range[1]"]];
  else if (ev["xaxis.range"]) range = ev["xaxis.range"];
  else if (!ev["xaxis.autorange"]) return;
  W.zoomed = range !== null;
  syncing = true;
  loadSeries(range).catch(showError).finally(() => { syncing = false; });
}

function sheetAnnotations(sheet, zones) {
  return sheet.zones.map((r, z) => ({
    x: (r[0] + r[1]) / 2, y: (r[2] + r[3]) / 2, showarrow: false,
    text: zones[z] ? `<b>${z + 1}</b><br>${fmt(zones[z].temperature_c)}°` : `<b>${z + 1}</b>`,
    font: { size: 11, color: "#fff" }, bgcolor: "rgba(0,0,0,0.35)",
  }));
}

async function loadSnapshot(zones) {
  const sh = await getJSON("/api/snapshot");
  W.sheetKind = sh.kind;
  const shapes = sh.zones.map((r) => ({
    type: "rect", x0: r[0], x1: r[1], y0: r[2], y1: r[3], line: { color: "#fff", width: 1.2 }, fillcolor: "rgba(0,0,0,0)",
  }));
  const trace = {
    type: "heatmap", z: sh.z || [[null]], x0: sh.dx / 2, dx: sh.dx, y0: sh.dx / 2, dy: sh.dx, colorscale: HEAT,
    colorbar: { title: { text: "°C" }, thickness: 12 }, hovertemplate: "%{z:.1f} °C<extra></extra>",
  };
  const layout = {
    margin: { l: 30, r: 4, t: 4, b: 24 },
    xaxis: { range: [0, sh.width], constrain: "domain", showgrid: false, zeroline: false },
    yaxis: { range: [sh.height, 0], scaleanchor: "x", showgrid: false, zeroline: false },
    shapes, annotations: sheetAnnotations(sh, zones), uirevision: "keep",
  };
  await Plotly.react("sheet-plot", [trace], layout, PLOT_CONFIG);
  W.sheet = sh;
  const what = sh.kind === "camera_c" ? "camera frame" : sh.kind === "sheet_c" ? "simulated sheet" : "zone map (no snapshot yet)";
  $("sheet-caption").textContent = sh.time_s === null ? what : `${what} at t = ${fmt(sh.time_s, 0)} s`;
}

function renderTable(zones) {
  const body = $("zone-table").tBodies[0];
  const cls = (e) => (e === null ? "" : Math.abs(e) <= 1 ? "ok" : Math.abs(e) <= 5 ? "warn" : "bad");
  body.replaceChildren(...zones.map((z) => {
    const tr = document.createElement("tr");
    const cells = [
      [String(z.zone), ""], [fmt(z.temperature_c), ""], [fmt(z.reference_c), ""],
      [(z.error_c > 0 ? "+" : "") + fmt(z.error_c, 2), cls(z.error_c)],
      [fmt(z.max_abs_error_after_1000s_c, 2), cls(z.max_abs_error_after_1000s_c)],
      [fmt(z.max_overshoot_c, 2), cls(z.max_overshoot_c)],
    ];
    for (const [text, c] of cells) {
      const td = document.createElement("td");
      td.textContent = text;
      if (c) td.className = c;
      tr.appendChild(td);
    }
    return tr;
  }));
}

function listText(items) {
  return items.length ? items.map((e) => `${e.status} ×${e.count} (last at k = ${e.last_k})`).join("; ") : "none";
}

function renderStatus(st) {
  $("run-title").textContent = `· run ${st.run_id} · ${st.scenario} · ${st.plant}${st.follow_latest ? " · following the latest run" : ""}`;
  const badge = $("run-status");
  badge.textContent = st.status;
  badge.className = "badge " + st.status.split(" ")[0];
  $("sample-k").textContent = String(st.k_last);
  $("sample-of").textContent = st.n_samples_planned ? `of ${st.n_samples_planned - 1} (${st.n_samples} stored)` : "";
  $("elapsed").textContent = `${fmtDuration(st.elapsed_s)} run time`;
  $("remaining").textContent = st.remaining_s === null ? "–" : `${fmtDuration(st.remaining_s)} of ${fmtDuration(st.duration_s)}`;
  $("started").textContent = (st.started_utc || "–").replace("T", " ").replace("+00:00", "") +
    (st.finished_utc ? ` → ${st.finished_utc.replace("T", " ").replace("+00:00", "")}` : "");
  const p = st.powers_w_last || [];
  const total = p.reduce((a, b) => a + b, 0);
  $("heaters").textContent = p.length ? (total === 0 ? "all off" : `${fmt(total, 0)} W total, max ${fmt(Math.max(...p), 0)} W`) : "–";
  $("last-step").textContent = st.last_sample_status || "–";
  const fb = $("fallbacks");
  fb.textContent = `${st.fallback_steps} steps` + (st.consecutive_fallbacks ? `, ${st.consecutive_fallbacks} in a row now` : "");
  fb.className = st.consecutive_fallbacks ? "alarm" : st.fallback_steps ? "warn" : "";
  const il = $("interlocks");
  il.textContent = listText(st.interlocks);
  il.className = st.interlocks.length ? "alarm" : "";
  $("events").textContent = listText(st.events);
  $("stop-request").textContent = st.stop_request ? `${st.stop_request.requested_utc.replace("T", " ")} by ${st.stop_request.source}` : "none";
  const btn = $("stop-button");
  btn.disabled = !st.running || st.stop_request !== null;
  $("token-input").hidden = !(CFG.remote && !token && st.running);
  if (!st.running && st.stop_request) $("stop-state").textContent = "heaters off";
  W.status = st.status;
}

function showError(e) {
  W.errors += 1;
  $("conn").textContent = `no answer from the watcher (${e.message || e})`;
}

async function init() {
  const st = await getJSON("/api/state?since=999999999");
  W.runId = st.run_id;
  W.version = st.version;
  W.zoomed = false;
  await loadSeries(null);
  await loadSnapshot(st.zones);
  W.snapshotKey = JSON.stringify(st.snapshot);
  renderStatus(st);
  renderTable(st.zones);
}

async function poll() {
  let delay = POLL_MS;
  try {
    const st = await getJSON(`/api/state?since=${W.chartK}`);
    W.polls += 1;
    $("conn").textContent = "";
    if (st.run_id !== W.runId || st.version !== W.version) {
      await init();
    } else {
      if (st.new === null || (!W.zoomed && W.appended > RESYNC_AFTER)) await loadSeries(null);
      else extendCharts(st.new);
      const key = JSON.stringify(st.snapshot);
      if (key !== W.snapshotKey || W.sheetKind === "zone_map") {
        W.snapshotKey = key;
        await loadSnapshot(st.zones);
      } else if (W.sheet && st.k_last !== W.shownK) {
        Plotly.relayout("sheet-plot", { annotations: sheetAnnotations(W.sheet, st.zones) });
      }
      renderStatus(st);
      renderTable(st.zones);
    }
    if (st.k_last !== W.shownK) {
      W.shownK = st.k_last;
      W.shownAt[st.k_last] = Date.now();
    }
    if (!st.running) delay = IDLE_POLL_MS;
  } catch (e) {
    showError(e);
    delay = IDLE_POLL_MS;
  } finally {
    setTimeout(poll, delay);
  }
}

async function requestStop() {
  if (!token) token = $("token-input").value.trim();
  if (!token) {
    $("token-input").hidden = false;
    $("stop-state").textContent = "give the token printed by `thermorust watch`";
    return;
  }
  const btn = $("stop-button");
  btn.disabled = true;
  $("stop-state").textContent = "asking the loop to stop…";
  try {
    const r = await fetch("/api/stop", {
      method: "POST", cache: "no-store",
      headers: { "Content-Type": "application/json", "X-Thermorust-Token": token },
      body: JSON.stringify({ run_id: W.runId }),
    });
    const ans = await r.json();
    if (r.status === 202) $("stop-state").textContent = "stop requested: heaters go off at the next period";
    else {
      $("stop-state").textContent = ans.error || `not stopped (run is ${ans.status})`;
      if (r.status === 403 && CFG.remote) token = null;
      btn.disabled = false;
    }
  } catch (e) {
    $("stop-state").textContent = `stop request failed: ${e.message || e}`;
    btn.disabled = false;
  }
}

async function main() {
  $("stop-button").addEventListener("click", requestStop);
  try {
    await init();
  } catch (e) {
    showError(e);
  }
  W.firstDrawMs = performance.now();
  W.shownK = W.chartK;
  W.shownAt[W.shownK] = Date.now();
  const tp = $("temp-plot"), pp = $("power-plot");
  tp.on("plotly_relayout", (ev) => onZoom(tp, pp, ev));
  pp.on("plotly_relayout", (ev) => onZoom(pp, tp, ev));
  setTimeout(poll, POLL_MS);
}

main();
