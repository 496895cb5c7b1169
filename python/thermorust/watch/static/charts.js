// thermorust watch: the page's charts, drawn on <canvas> by this file alone (no third-party script;
// docs/live-view.md says why). Exposes window.ThermoCharts = { LineChart, HeatMap }.
//
// LineChart: lines over a shared x axis, with axes, ticks, an HTML legend (a click hides a group),
// a hover readout, zoom by drag-select along x and reset by double click. Each trace is drawn with at
// most four vertices per pixel column (first, min, max, last of the samples in that column), so
// drawing costs the plot's width, not the trace's length, and no peak is lost.
// HeatMap: a 2-D field painted from an ImageData, scaled without smoothing, with a colour bar and
// labelled rectangles (the zone grid) over it.
"use strict";

(function (global) {
  const FONT = '11px system-ui, -apple-system, "Segoe UI", sans-serif';
  const BOLD = 'bold 11px system-ui, -apple-system, "Segoe UI", sans-serif';
  const INK = "#334155";
  const GRID = "#e8ebef";
  const MIN_DRAG_PX = 4; // a shorter drag is a click, not a zoom

  // first index i with a[i] >= v (a sorted ascending)
  function lowerBound(a, v) {
    let lo = 0, hi = a.length;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (a[mid] < v) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }
  // first index i with a[i] > v
  function upperBound(a, v) {
    let lo = 0, hi = a.length;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (a[mid] <= v) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }

  // "nice" ticks: steps of 1, 2 or 5 times a power of ten, about `n` of them over [lo, hi]
  function ticks(lo, hi, n) {
    if (!(hi > lo)) return { values: [lo], step: 1 };
    const raw = (hi - lo) / Math.max(n, 1);
    const mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const f = raw / mag;
    const step = (f < 1.5 ? 1 : f < 3 ? 2 : f < 7 ? 5 : 10) * mag;
    const first = Math.ceil(lo / step - 1e-9);
    const values = [];
    for (let i = first; i * step <= hi + step * 1e-9; i++) values.push(i * step);
    return { values, step };
  }
  function tickLabel(v, step) {
    const digits = Math.min(Math.max(0, -Math.floor(Math.log10(step) + 1e-9)), 6);
    const s = v.toFixed(digits);
    return s === "-0" ? "0" : s;
  }

  // size a canvas to w x h CSS pixels at the screen's pixel ratio; returns its context in CSS pixels
  function fit(canvas, w, h) {
    const r = global.devicePixelRatio || 1;
    const W = Math.round(w * r), H = Math.round(h * r);
    if (canvas.width !== W || canvas.height !== H) {
      canvas.width = W;
      canvas.height = H;
      canvas.style.width = `${w}px`;
      canvas.style.height = `${h}px`;
    }
    const ctx = canvas.getContext("2d");
    ctx.setTransform(r, 0, 0, r, 0, 0);
    ctx.clearRect(0, 0, w, h);
    return ctx;
  }

  function el(tag, cls, parent) {
    const e = document.createElement(tag);
    if (cls) e.className = cls;
    if (parent) parent.appendChild(e);
    return e;
  }

  function yLabel(ctx, text, x, y) {
    ctx.save();
    ctx.translate(x, y);
    ctx.rotate(-Math.PI / 2);
    ctx.textAlign = "center";
    ctx.textBaseline = "top";
    ctx.fillText(text, 0, 0);
    ctx.restore();
  }

  class LineChart {
    // opts: { xlabel, ylabel, yRange: [lo, hi] (fixed; else fitted to the visible data), step (hold
    // each value until the next sample, as a zero-order hold does), onZoom(range | null) (called on
    // the user's drag-select or double click) }
    constructor(host, opts) {
      this.opts = opts || {};
      this.series = []; // { name, color, width, dash, group, legend, tooltip, hidden, x: [], y: [] }
      this.view = null; // [x0, x1], or null: all the data
      this.draws = 0;
      this.margin = { l: 54, r: 10, t: 8, b: 36 };
      host.classList.add("chart");
      this.area = el("div", "chart-area", host);
      this.canvas = el("canvas", "chart-base", this.area);
      this.overlay = el("canvas", "chart-overlay", this.area);
      this.tip = el("div", "chart-tip", this.area);
      this.tip.hidden = true;
      this.legend = el("div", "chart-legend", host);
      this._drag = null;
      this._hoverX = null;
      this.overlay.addEventListener("mousedown", (e) => this._down(e));
      global.addEventListener("mousemove", (e) => this._move(e));
      global.addEventListener("mouseup", (e) => this._up(e));
      this.overlay.addEventListener("mouseleave", () => { if (!this._drag) this._hover(null); });
      this.overlay.addEventListener("dblclick", (e) => { e.preventDefault(); this.setView(null, true); });
      if (global.ResizeObserver) new ResizeObserver(() => this.draw()).observe(this.area);
    }

    // trace definitions; a trace keeps its hidden state when redefined with the same name
    setSeries(defs) {
      const hidden = new Set(this.series.filter((s) => s.hidden).map((s) => s.name));
      this.series = defs.map((d) => ({ width: 1.5, legend: true, tooltip: true, ...d, hidden: hidden.has(d.name), x: [], y: [] }));
      this.legend.replaceChildren();
      for (const s of this.series) {
        if (!s.legend) continue;
        const item = el("span", "legend-item", this.legend);
        item.title = "click: hide or show";
        el("i", "swatch", item).style.background = s.color;
        item.appendChild(document.createTextNode(s.name));
        item.classList.toggle("off", s.hidden);
        item.addEventListener("click", () => {
          const hide = !s.hidden;
          for (const t of this.series) if ((t.group ?? t.name) === (s.group ?? s.name)) t.hidden = hide;
          item.classList.toggle("off", hide);
          this.draw();
        });
      }
    }

    // data[i] = { x: [...], y: [...] } for trace i (x ascending); view: the x window to show
    setData(data, view) {
      data.forEach((d, i) => {
        if (this.series[i]) {
          this.series[i].x = d.x;
          this.series[i].y = d.y;
        }
      });
      if (view !== undefined) this.view = view;
      this.draw();
    }

    // one new point per trace at x; points not after a trace's last x are dropped (a reload may
    // already hold them), so x stays ascending
    append(x, ys) {
      let added = false;
      for (let k = 0; k < x.length; k++) {
        this.series.forEach((s, i) => {
          if (s.x.length && x[k] <= s.x[s.x.length - 1]) return;
          s.x.push(x[k]);
          s.y.push(ys[i][k]);
          added = true;
        });
      }
      if (added) this.draw();
    }

    setView(range, byUser) {
      this.view = range ? [Math.min(range[0], range[1]), Math.max(range[0], range[1])] : null;
      this.draw();
      if (byUser && this.opts.onZoom) this.opts.onZoom(this.view);
    }

    xRange() {
      if (this.view) return this.view;
      let lo = Infinity, hi = -Infinity;
      for (const s of this.series) {
        if (s.hidden || !s.x.length) continue;
        lo = Math.min(lo, s.x[0]);
        hi = Math.max(hi, s.x[s.x.length - 1]);
      }
      if (!isFinite(lo)) return [0, 1];
      // a little room after the newest sample, so its step (a stop's drop to 0 W) is not on the frame
      return hi > lo ? [lo, hi + 0.015 * (hi - lo)] : [lo - 1, lo + 1];
    }

    yRange(xr) {
      if (this.opts.yRange) return this.opts.yRange;
      let lo = Infinity, hi = -Infinity;
      for (const s of this.series) {
        if (s.hidden) continue;
        const i1 = upperBound(s.x, xr[1]);
        for (let i = lowerBound(s.x, xr[0]); i < i1; i++) {
          const v = s.y[i];
          if (v === null) continue;
          if (v < lo) lo = v;
          if (v > hi) hi = v;
        }
      }
      if (!isFinite(lo)) return [0, 1];
      const pad = hi > lo ? 0.04 * (hi - lo) : 1;
      return [lo - pad, hi + pad];
    }

    draw() {
      const w = this.area.clientWidth, h = this.area.clientHeight;
      if (!w || !h) return;
      const ctx = fit(this.canvas, w, h);
      fit(this.overlay, w, h);
      const m = this.margin;
      const P = { l: m.l, r: w - m.r, t: m.t, b: h - m.b };
      const xr = this.xRange(), yr = this.yRange(xr);
      this.frame = { P, xr, yr };
      const X = (v) => P.l + ((v - xr[0]) * (P.r - P.l)) / (xr[1] - xr[0]);
      const Y = (v) => P.b - ((v - yr[0]) * (P.b - P.t)) / (yr[1] - yr[0]);
      ctx.font = FONT;
      ctx.fillStyle = INK;
      ctx.strokeStyle = GRID;
      ctx.lineWidth = 1;
      // grid and tick labels
      const xt = ticks(xr[0], xr[1], Math.max(2, Math.floor((P.r - P.l) / 90)));
      const yt = ticks(yr[0], yr[1], Math.max(2, Math.floor((P.b - P.t) / 40)));
      ctx.beginPath();
      for (const v of xt.values) { const px = Math.round(X(v)) + 0.5; ctx.moveTo(px, P.t); ctx.lineTo(px, P.b); }
      for (const v of yt.values) { const py = Math.round(Y(v)) + 0.5; ctx.moveTo(P.l, py); ctx.lineTo(P.r, py); }
      ctx.stroke();
      ctx.textAlign = "center";
      ctx.textBaseline = "top";
      for (const v of xt.values) {
        const label = tickLabel(v, xt.step), half = ctx.measureText(label).width / 2;
        ctx.fillText(label, Math.min(X(v), w - half - 1), P.b + 4); // the last one stays on the canvas
      }
      ctx.textAlign = "right";
      ctx.textBaseline = "middle";
      for (const v of yt.values) ctx.fillText(tickLabel(v, yt.step), P.l - 5, Y(v));
      ctx.textAlign = "center";
      ctx.textBaseline = "bottom";
      if (this.opts.xlabel) ctx.fillText(this.opts.xlabel, (P.l + P.r) / 2, h - 2);
      if (this.opts.ylabel) yLabel(ctx, this.opts.ylabel, 2, (P.t + P.b) / 2);
      // traces, clipped to the plot area
      ctx.save();
      ctx.beginPath();
      ctx.rect(P.l, P.t, P.r - P.l, P.b - P.t);
      ctx.clip();
      for (const s of this.series) if (!s.hidden) this._trace(ctx, s, xr, X, Y);
      ctx.restore();
      ctx.strokeStyle = "#94a3b8";
      ctx.strokeRect(P.l + 0.5, P.t + 0.5, P.r - P.l - 1, P.b - P.t - 1);
      this.draws += 1;
      if (this._hoverX !== null) this._hover(this._hoverX);
    }

    // min/max decimation per pixel column (M4): a column holding several samples is drawn as its
    // first sample, a vertical stroke over its min..max, and its last sample
    _trace(ctx, s, xr, X, Y) {
      const x = s.x, y = s.y;
      const i0 = Math.max(lowerBound(x, xr[0]) - 1, 0); // one sample either side runs to the edges
      const i1 = Math.min(upperBound(x, xr[1]) + 1, x.length);
      if (i1 <= i0) return;
      ctx.beginPath();
      ctx.strokeStyle = s.color;
      ctx.lineWidth = s.width;
      ctx.setLineDash(s.dash || []);
      ctx.lineJoin = "round";
      let col = null, fx = 0, fy = 0, lo = 0, hi = 0, lx = 0, ly = 0, cnt = 0, prevY = null;
      const step = !!this.opts.step;
      const flush = () => {
        if (col === null) return;
        if (prevY === null) ctx.moveTo(fx, fy);
        else {
          if (step) ctx.lineTo(fx, prevY);
          ctx.lineTo(fx, fy);
        }
        if (cnt > 1) {
          const cx = (fx + lx) / 2;
          ctx.lineTo(cx, lo);
          ctx.lineTo(cx, hi);
          ctx.lineTo(lx, ly);
        }
        prevY = ly;
        col = null;
      };
      for (let i = i0; i < i1; i++) {
        const v = y[i];
        if (v === null || v === undefined) { flush(); prevY = null; continue; } // a gap in the data
        const px = X(x[i]), py = Y(v), c = Math.floor(px);
        if (c !== col) {
          flush();
          col = c; fx = lx = px; fy = ly = lo = hi = py; cnt = 1;
        } else {
          lx = px; ly = py; cnt += 1;
          if (py < lo) lo = py;
          if (py > hi) hi = py;
        }
      }
      flush();
      ctx.stroke();
      ctx.setLineDash([]);
    }

    _pxToX(px) {
      const { P, xr } = this.frame;
      return xr[0] + ((px - P.l) * (xr[1] - xr[0])) / (P.r - P.l);
    }
    _local(e) {
      const r = this.overlay.getBoundingClientRect();
      return [e.clientX - r.left, e.clientY - r.top];
    }
    _inPlot(px, py) {
      const P = this.frame && this.frame.P;
      return !!P && px >= P.l && px <= P.r && py >= P.t && py <= P.b;
    }
    _down(e) {
      if (e.button !== 0 || !this.frame) return;
      const [px, py] = this._local(e);
      if (!this._inPlot(px, py)) return;
      e.preventDefault();
      this._drag = { x0: px, x1: px };
      this._hover(null);
    }
    _move(e) {
      if (!this.frame) return;
      const [px, py] = this._local(e);
      const P = this.frame.P;
      if (this._drag) {
        this._drag.x1 = Math.min(Math.max(px, P.l), P.r);
        const ctx = fit(this.overlay, this.area.clientWidth, this.area.clientHeight);
        const a = Math.min(this._drag.x0, this._drag.x1), b = Math.max(this._drag.x0, this._drag.x1);
        ctx.fillStyle = "rgba(37, 99, 235, 0.12)";
        ctx.strokeStyle = "rgba(37, 99, 235, 0.7)";
        ctx.fillRect(a, P.t, b - a, P.b - P.t);
        ctx.strokeRect(a + 0.5, P.t + 0.5, b - a, P.b - P.t - 1);
      } else if (e.target === this.overlay) {
        this._hover(this._inPlot(px, py) ? px : null);
      }
    }
    _up(e) {
      const d = this._drag;
      if (!d) return;
      this._drag = null;
      fit(this.overlay, this.area.clientWidth, this.area.clientHeight);
      if (Math.abs(d.x1 - d.x0) < MIN_DRAG_PX) return;
      this.setView([this._pxToX(Math.min(d.x0, d.x1)), this._pxToX(Math.max(d.x0, d.x1))], true);
      e.preventDefault();
    }

    // a vertical line at the nearest sample and each shown trace's value there
    _hover(px) {
      this._hoverX = px;
      const ctx = fit(this.overlay, this.area.clientWidth, this.area.clientHeight);
      const first = this.series.find((s) => !s.hidden && s.tooltip && s.x.length);
      if (px === null || !first) { this.tip.hidden = true; return; }
      const { P, xr } = this.frame;
      const xv = this._pxToX(px);
      const nearest = (s) => {
        const i = lowerBound(s.x, xv);
        if (i === 0) return 0;
        if (i >= s.x.length) return s.x.length - 1;
        return xv - s.x[i - 1] <= s.x[i] - xv ? i - 1 : i;
      };
      const xs = first.x[nearest(first)];
      const lx = P.l + ((xs - xr[0]) * (P.r - P.l)) / (xr[1] - xr[0]);
      ctx.strokeStyle = "rgba(51, 65, 85, 0.5)";
      ctx.beginPath();
      ctx.moveTo(Math.round(lx) + 0.5, P.t);
      ctx.lineTo(Math.round(lx) + 0.5, P.b);
      ctx.stroke();
      const lines = [`${this.opts.xlabel || "x"}: ${+xs.toFixed(3)}`];
      for (const s of this.series) {
        if (s.hidden || !s.tooltip || !s.x.length) continue;
        const v = s.y[nearest(s)];
        lines.push(`${s.name}: ${v === null ? "–" : +v.toFixed(2)}`);
      }
      this.tip.textContent = lines.join("\n");
      this.tip.hidden = false;
      const right = lx < (P.l + P.r) / 2;
      this.tip.style.left = right ? `${lx + 10}px` : "";
      this.tip.style.right = right ? "" : `${this.area.clientWidth - lx + 10}px`;
      this.tip.style.top = `${P.t + 4}px`;
    }
  }

  // colour map: linear between "#rrggbb" stops [[pos, colour], ...] in 256 steps
  function lut(stops) {
    const rgb = stops.map(([p, c]) => [p, parseInt(c.slice(1, 3), 16), parseInt(c.slice(3, 5), 16), parseInt(c.slice(5, 7), 16)]);
    const out = new Uint8ClampedArray(256 * 3);
    for (let i = 0; i < 256; i++) {
      const t = i / 255;
      let j = 1;
      while (j < rgb.length - 1 && rgb[j][0] < t) j++;
      const a = rgb[j - 1], b = rgb[j];
      const f = b[0] > a[0] ? Math.min(Math.max((t - a[0]) / (b[0] - a[0]), 0), 1) : 0;
      for (let c = 0; c < 3; c++) out[3 * i + c] = a[c + 1] + f * (b[c + 1] - a[c + 1]);
    }
    return out;
  }

  class HeatMap {
    // opts: { unit (colour bar title), stops (colour map) }
    constructor(host, opts) {
      this.opts = opts || {};
      this.lut = lut(this.opts.stops || [[0, "#000000"], [1, "#ffffff"]]);
      this.field = null;
      this.labels = [];
      this.draws = 0;
      host.classList.add("chart");
      this.area = el("div", "chart-area", host);
      this.canvas = el("canvas", "chart-base", this.area);
      this.image = document.createElement("canvas"); // the field at one pixel per cell
      if (global.ResizeObserver) new ResizeObserver(() => this.draw()).observe(this.area);
    }

    // f: { z: rows of values (null: no value) or null, dx: cell size in the field's coordinates,
    // width, height: the field's extent, zones: [[x0, x1, y0, y1], ...] } ; labels: [[title, text], ...]
    set(f, labels) {
      this.field = f;
      this.labels = labels || [];
      const z = f.z;
      this.range = null;
      if (z && z.length && z[0].length) {
        const ny = z.length, nx = z[0].length;
        let lo = Infinity, hi = -Infinity;
        for (const row of z) for (const v of row) if (v !== null) { if (v < lo) lo = v; if (v > hi) hi = v; }
        if (isFinite(lo)) {
          if (!(hi > lo)) { lo -= 0.5; hi += 0.5; }
          this.range = [lo, hi];
          this.image.width = nx;
          this.image.height = ny;
          const ictx = this.image.getContext("2d");
          const img = ictx.createImageData(nx, ny);
          const px = img.data, L = this.lut, k = 255 / (hi - lo);
          for (let r = 0; r < ny; r++) {
            for (let c = 0; c < nx; c++) {
              const v = z[r][c], o = 4 * (r * nx + c);
              if (v === null) { px[o + 3] = 0; continue; }
              const i = 3 * Math.min(Math.max(Math.round((v - lo) * k), 0), 255);
              px[o] = L[i]; px[o + 1] = L[i + 1]; px[o + 2] = L[i + 2]; px[o + 3] = 255;
            }
          }
          ictx.putImageData(img, 0, 0);
        }
      }
      this.draw();
    }

    setLabels(labels) {
      this.labels = labels;
      this.draw();
    }

    draw() {
      const f = this.field;
      const w = this.area.clientWidth, h = this.area.clientHeight;
      if (!f || !w || !h) return;
      const ctx = fit(this.canvas, w, h);
      const m = { l: 36, r: 62, t: 6, b: 22 };
      // equal scale on both axes (the sheet is not stretched); y grows downwards, as in the image
      const s = Math.min((w - m.l - m.r) / f.width, (h - m.t - m.b) / f.height);
      const P = { l: m.l, t: m.t, r: m.l + f.width * s, b: m.t + f.height * s };
      const X = (v) => P.l + v * s, Y = (v) => P.t + v * s;
      ctx.fillStyle = "#cbd5e1";
      ctx.fillRect(P.l, P.t, P.r - P.l, P.b - P.t);
      if (this.range) {
        ctx.save();
        ctx.beginPath();
        ctx.rect(P.l, P.t, P.r - P.l, P.b - P.t);
        ctx.clip();
        ctx.imageSmoothingEnabled = false;
        const d = f.dx || 1;
        ctx.drawImage(this.image, X(0), Y(0), this.image.width * d * s, this.image.height * d * s);
        ctx.restore();
      }
      ctx.font = FONT;
      ctx.fillStyle = INK;
      ctx.strokeStyle = INK;
      const xt = ticks(0, f.width, Math.max(2, Math.floor((P.r - P.l) / 60)));
      const yt = ticks(0, f.height, Math.max(2, Math.floor((P.b - P.t) / 40)));
      ctx.textAlign = "center";
      ctx.textBaseline = "top";
      for (const v of xt.values) ctx.fillText(tickLabel(v, xt.step), X(v), P.b + 3);
      ctx.textAlign = "right";
      ctx.textBaseline = "middle";
      for (const v of yt.values) ctx.fillText(tickLabel(v, yt.step), P.l - 4, Y(v));
      ctx.strokeStyle = "#94a3b8";
      ctx.strokeRect(P.l + 0.5, P.t + 0.5, P.r - P.l - 1, P.b - P.t - 1);
      // the zone grid, each zone's number and label
      ctx.strokeStyle = "#ffffff";
      ctx.lineWidth = 1.2;
      ctx.textAlign = "center";
      (f.zones || []).forEach((r, i) => {
        const x0 = X(r[0]), x1 = X(r[1]), y0 = Y(r[2]), y1 = Y(r[3]);
        ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
        const [title, text] = this.labels[i] || [String(i + 1), ""];
        const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
        const tw = Math.max(ctx.measureText(title).width, ctx.measureText(text).width) + 6;
        ctx.fillStyle = "rgba(0, 0, 0, 0.45)";
        ctx.fillRect(cx - tw / 2, cy - (text ? 14 : 8), tw, text ? 28 : 16);
        ctx.fillStyle = "#ffffff";
        ctx.font = BOLD;
        ctx.fillText(title, cx, text ? cy - 6 : cy);
        ctx.font = FONT;
        if (text) ctx.fillText(text, cx, cy + 7);
      });
      ctx.lineWidth = 1;
      this._colorbar(ctx, P);
      this.draws += 1;
    }

    _colorbar(ctx, P) {
      if (!this.range) return;
      const [lo, hi] = this.range;
      const x = P.r + 10, bw = 12, t = P.t + 16, b = P.b;
      const L = this.lut;
      for (let py = t; py < b; py++) {
        const i = 3 * Math.round((255 * (b - py)) / (b - t));
        ctx.fillStyle = `rgb(${L[i]},${L[i + 1]},${L[i + 2]})`;
        ctx.fillRect(x, py, bw, 1);
      }
      ctx.strokeStyle = "#94a3b8";
      ctx.strokeRect(x + 0.5, t + 0.5, bw - 1, b - t - 1);
      ctx.fillStyle = INK;
      ctx.textAlign = "left";
      ctx.textBaseline = "middle";
      const tk = ticks(lo, hi, Math.max(2, Math.floor((b - t) / 36)));
      for (const v of tk.values) ctx.fillText(tickLabel(v, tk.step), x + bw + 3, b - ((v - lo) * (b - t)) / (hi - lo));
      ctx.textBaseline = "top";
      ctx.fillText(this.opts.unit || "", x, P.t);
    }
  }

  global.ThermoCharts = { LineChart, HeatMap, lowerBound, upperBound, ticks };
})(window);
