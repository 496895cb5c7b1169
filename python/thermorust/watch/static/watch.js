// thermorust watch: the live page. Polls the watcher's JSON API and draws with charts.js (this
// package's own canvas charts). The only request that changes anything is the stop.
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

const CH = window.ThermoCharts;
const charts = (W.charts = {});
let seriesSeq = 0; // the newest /api/series request; an older answer arriving later is dropped

function makeCharts() {
  charts.temps = new CH.LineChart($("temp-plot"), { xlabel: "run time [s]", ylabel: "T [°C]", onZoom });
  charts.powers = new CH.LineChart($("power-plot"), { xlabel: "run time [s]", ylabel: "P [W]", yRange: [-10, 520], step: true, onZoom });
  charts.sheet = new CH.HeatMap($("sheet-plot"), { unit: "°C", stops: HEAT });
}

function defineSeries() {
  const t = [];
  for (let z = 0; z < nZones; z++) t.push({ name: `Z${z + 1}`, group: `z${z}`, color: color(z), width: 1.5 });
  for (let z = 0; z < nZones; z++) {
    t.push({ name: `ref ${z + 1}`, group: `z${z}`, color: color(z), width: 1, dash: [2, 3], legend: false, tooltip: false });
  }
  charts.temps.setSeries(t);
  charts.powers.setSeries([...Array(nHeaters).keys()].map((h) => ({ name: `H${h + 1}`, color: color(h), width: 1.2 })));
}

async function loadSeries(range) {
  const seq = ++seriesSeq;
  const q = range ? `?t0=${range[0]}&t1=${range[1]}` : "";
  const s = await getJSON(`/api/series${q}`);
  if (W.timing && W.timing.seriesJson === undefined) W.timing.seriesJson = performance.now();
  if (seq !== seriesSeq) return s;
  if (s.temps.length !== nZones || s.powers.length !== nHeaters || !charts.temps.series.length) {
    nZones = s.temps.length;
    nHeaters = s.powers.length;
    defineSeries();
  }
  charts.temps.setData(s.temps.concat(s.refs), range);
  charts.powers.setData(s.powers, range);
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
  charts.temps.append(nw.t, nw.temps.concat(nw.refs));
  charts.powers.append(nw.t, nw.powers);
  W.chartK = Math.max(W.chartK, nw.k[n - 1]);
  W.appended += n;
}

// a drag-select or double click on either chart: both show the window, then its samples at full
// resolution (or the whole run, downsampled, after a double click)
function onZoom(range) {
  W.zoomed = range !== null;
  charts.temps.setView(range);
  charts.powers.setView(range);
  loadSeries(range).catch(showError);
}

function sheetLabels(sheet, zones) {
  return sheet.zones.map((r, z) => [String(z + 1), zones[z] ? `${fmt(zones[z].temperature_c)}°` : ""]);
}

async function loadSnapshot(zones, pending) {
  const sh = await (pending || getJSON("/api/snapshot"));
  W.sheetKind = sh.kind;
  charts.sheet.set(sh, sheetLabels(sh, await zones));
  W.sheet = sh;
  const what = sh.kind === "camera_c" ? "camera frame" : sh.kind === "sheet_c" ? "simulated sheet" : "zone map (no snapshot yet)";
  $("sheet-caption").textContent = sh.time_s === null ? what : `${what} at t = ${fmt(sh.time_s, 0)} s`;
}

// the zone map (before the run's first snapshot): the watcher's /api/snapshot puts zone z at row
// z // cols, column z % cols; the same from the zone table the state already carries
function zoneMapFrom(st) {
  const sh = W.sheet, zones = st.zones;
  if (!sh || zones.length !== sh.width * sh.height) return;
  const z = [];
  for (let r = 0; r < sh.height; r++) z.push(zones.slice(r * sh.width, (r + 1) * sh.width).map((e) => e.temperature_c));
  W.sheet = { ...sh, z, time_s: st.elapsed_s };
  charts.sheet.set(W.sheet, sheetLabels(W.sheet, zones));
  $("sheet-caption").textContent = `zone map (no snapshot yet) at t = ${fmt(st.elapsed_s, 0)} s`;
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

// the first draw: status, series and sheet requested together; W.timing has the phases (ms since
// navigation start) for benchmarks/watch_live.py
async function init() {
  const T = (W.timing = { script: performance.now() });
  const stP = getJSON("/api/state?since=999999999").then((st) => { T.state = performance.now(); return st; });
  const seriesP = loadSeries(null).then((s) => { T.charts = performance.now(); return s; });
  const sheetP = loadSnapshot(stP.then((st) => st.zones), getJSON("/api/snapshot")).then(() => { T.sheet = performance.now(); });
  const st = await stP;
  W.runId = st.run_id;
  W.version = st.version;
  W.zoomed = false;
  renderStatus(st);
  renderTable(st.zones);
  W.statusK = st.k_last;
  await Promise.all([seriesP, sheetP]);
  W.snapshotKey = JSON.stringify(st.snapshot);
  T.done = performance.now();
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
      if (st.new === null || (!W.zoomed && W.appended > RESYNC_AFTER)) {
        W.zoomed = false; // more arrived than one poll carries: the whole run again
        await loadSeries(null);
      }
      else extendCharts(st.new);
      const key = JSON.stringify(st.snapshot);
      if (key !== W.snapshotKey) {
        W.snapshotKey = key;
        await loadSnapshot(st.zones);
      } else if (W.sheetKind === "zone_map" && st.k_last !== W.shownK) {
        zoneMapFrom(st); // no request: the zone map is the zone temperatures on the grid
      } else if (W.sheet && st.k_last !== W.shownK) {
        charts.sheet.setLabels(sheetLabels(W.sheet, st.zones));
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
  makeCharts();
  try {
    await init();
  } catch (e) {
    showError(e);
  }
  W.firstDrawMs = performance.now();
  // shown: in the charts and in the status, which were read one after the other
  W.shownK = Math.min(W.chartK, W.statusK ?? -1);
  W.shownAt[W.shownK] = Date.now();
  setTimeout(poll, POLL_MS);
}

main();
