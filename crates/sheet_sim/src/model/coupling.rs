//! Radiative coupling of the sheet to the heater bank for one gap field (exact C-13 view
//! factors, or values from the sag table): dense (every heater-element pair, the default) or
//! sparse (`solver.coupling_radius_m` > 0: exact pairs in a window around each heater, the far
//! field aggregated per tile of elements).
use super::geometry::Geometry;
use crate::config::{PlantConfig, SIGMA};
use crate::viewfactor::parallel_rect;

/// Element window of one heater in the sparse coupling: rows iy0..iy1 of columns ix0..ix1,
/// packed row by row from `offset` (so each row is one contiguous run, as in the dense layout).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub ix0: usize,
    pub ix1: usize,
    pub iy0: usize,
    pub iy1: usize,
    pub offset: usize,
}

impl Window {
    pub fn width(&self) -> usize {
        self.ix1 - self.ix0
    }
    pub fn len(&self) -> usize {
        self.width() * (self.iy1 - self.iy0)
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn contains(&self, ix: usize, iy: usize) -> bool {
        (self.ix0..self.ix1).contains(&ix) && (self.iy0..self.iy1).contains(&iy)
    }
}

/// Far field of the sparse coupling. The elements are tiled `tx` x `ty`; heater h is far from
/// tile t when t is outside h's window (windows are whole tiles, so a tile's elements share one
/// far set). Element i in tile t then receives `g_tail[i] * sum_h w[t, h] theta_h^4` with
/// g_tail[i] the exact sum of its far coefficients and w[t, h] the tile's exact far
/// coefficients normalised to 1: exact when the far heaters are equally hot, and exact in
/// every tile's total whatever their temperatures (it only redistributes within a tile).
#[derive(Debug, Clone, PartialEq)]
pub struct FarField {
    pub tx: usize,
    pub ty: usize,
    pub ntx: usize,
    pub nty: usize,
    /// CSR over tiles: far heaters of tile t are `heater[ptr[t]..ptr[t + 1]]`, weights `weight`.
    pub ptr: Vec<usize>,
    pub heater: Vec<usize>,
    pub weight: Vec<f64>,
    /// Per element: the sum of its far coefficients (same units as `Coupling::g`).
    pub g_tail: Vec<f64>,
    /// Per element: its tile index.
    pub tile_of: Vec<u32>,
}

/// Radiative coupling of the sheet to the bank for one gap field. Heater-major layouts
/// [heater][element] so per-step loops run over contiguous elements and vectorise.
#[derive(Debug, Clone)]
pub struct Coupling {
    /// F_{i->h}, heater-major: dense (every element), or each heater's window packed (sparse).
    pub f: Vec<f64>,
    /// alpha eps sigma A_h F_{h->i} = alpha eps sigma area_factor A_i F_{i->h}, laid out as `f`.
    pub g: Vec<f64>,
    /// Sum over every heater of the element's g (exact in both layouts: all pairs).
    pub g_sum: Vec<f64>,
    /// alpha sigma A_i (2 - sum_h F_{i->h}), the sum over every heater (both layouts).
    pub loss: Vec<f64>,
    /// Sparse layout: one window per heater; empty for the dense layout.
    pub windows: Vec<Window>,
    pub far: Option<FarField>,
    /// kg * emissivity factor per heater (g = this x F).
    pub(crate) g_per_f: Vec<f64>,
    /// Elements per grid row.
    pub(crate) nx: usize,
}

/// View-factor sums of one gap field in the sparse layout, before the coefficients (F units;
/// `esum`, `tail` and `tile` weighted by the heater emissivity factors).
#[derive(Debug, Clone, Default)]
pub(crate) struct SparseRaw {
    pub near: Vec<f64>,
    pub fsum: Vec<f64>,
    pub esum: Vec<f64>,
    pub tail: Vec<f64>,
    pub tile: Vec<f64>,
}

impl SparseRaw {
    /// Every array as one slice per field, in a fixed order (the sag table interpolates them).
    pub(crate) fn fields_mut(&mut self) -> [&mut Vec<f64>; 5] {
        [&mut self.near, &mut self.fsum, &mut self.esum, &mut self.tail, &mut self.tile]
    }
}

/// Tile side / radius. The far field's error is a redistribution within a tile, so it grows
/// with the tile; its cost is tiles x far heaters. A quarter: zone errors under 0.05 C at
/// radius 0.45 m on the 48..240 banks (a half doubled them; benchmarks/RESULTS.md section 20).
pub const TILE_FRACTION: f64 = 0.25;

/// Window and tile structure of the sparse coupling (fixed by the geometry and the radius).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SparseLayout {
    pub windows: Vec<Window>,
    pub far: FarField,
}

impl SparseLayout {
    /// Heater h's window: the tiles that overlap its face grown by `radius` on every side.
    /// Tiles are about TILE_FRACTION x radius on a side.
    pub fn new(cfg: &PlantConfig, geo: &Geometry) -> Self {
        let r = cfg.solver.coupling_radius_m;
        let (nx, ny) = (geo.nx, geo.ny);
        let tx = ((TILE_FRACTION * r / geo.dx).round() as usize).clamp(1, nx);
        let ty = ((TILE_FRACTION * r / geo.dy).round() as usize).clamp(1, ny);
        let (ntx, nty) = (nx.div_ceil(tx), ny.div_ceil(ty));
        // Element range [lo, hi) covering [a, b] (in m), rounded out to whole tiles.
        let span = |a: f64, b: f64, d: f64, t: usize, n: usize| -> (usize, usize) {
            let lo = (a / d).floor().clamp(0.0, n as f64) as usize;
            let hi = (b / d).ceil().clamp(0.0, n as f64) as usize;
            if lo >= hi {
                return (0, 0);
            }
            ((lo / t) * t, (hi.div_ceil(t) * t).min(n))
        };
        let mut windows = Vec::with_capacity(geo.heaters.len());
        let mut offset = 0;
        for hr in &geo.heaters {
            let (ix0, ix1) = span(hr.x0 - r, hr.x1 + r, geo.dx, tx, nx);
            let (iy0, iy1) = span(hr.y0 - r, hr.y1 + r, geo.dy, ty, ny);
            let (ix0, ix1, iy0, iy1) = if ix0 == ix1 || iy0 == iy1 { (0, 0, 0, 0) } else { (ix0, ix1, iy0, iy1) };
            let w = Window { ix0, ix1, iy0, iy1, offset };
            offset += w.len();
            windows.push(w);
        }
        let mut ptr = vec![0];
        let mut heater = Vec::new();
        for t in 0..ntx * nty {
            // the tile's first element decides (windows are whole tiles)
            let (ix, iy) = ((t % ntx) * tx, (t / ntx) * ty);
            for (h, w) in windows.iter().enumerate() {
                if !w.contains(ix, iy) {
                    heater.push(h);
                }
            }
            ptr.push(heater.len());
        }
        let tile_of = (0..nx * ny).map(|i| (((i / nx) / ty) * ntx + (i % nx) / tx) as u32).collect();
        let weight = vec![0.0; heater.len()];
        let far = FarField { tx, ty, ntx, nty, ptr, heater, weight, g_tail: vec![0.0; nx * ny], tile_of };
        SparseLayout { windows, far }
    }

    pub fn n_near(&self) -> usize {
        self.windows.last().map_or(0, |w| w.offset + w.len())
    }

    /// Sums of the view factors `fv(h, i)` (every pair evaluated once, heater by heater).
    pub fn raw(&self, geo: &Geometry, e: &[f64], fv: impl Fn(usize, usize) -> f64) -> SparseRaw {
        let n = geo.nx * geo.ny;
        let nx = geo.nx;
        let far = &self.far;
        let mut raw = SparseRaw {
            near: vec![0.0; self.n_near()],
            fsum: vec![0.0; n],
            esum: vec![0.0; n],
            tail: vec![0.0; n],
            tile: vec![0.0; far.heater.len()],
        };
        // position of heater h in each tile's far list, if far (filled per heater below)
        let n_tiles = far.ntx * far.nty;
        let mut slot = vec![usize::MAX; n_tiles];
        let mut col = vec![0.0; n];
        for (h, w) in self.windows.iter().enumerate() {
            for (i, c) in col.iter_mut().enumerate() {
                *c = fv(h, i);
            }
            for t in 0..n_tiles {
                let ks = &far.heater[far.ptr[t]..far.ptr[t + 1]];
                slot[t] = ks.binary_search(&h).map_or(usize::MAX, |k| far.ptr[t] + k);
            }
            for (i, &c) in col.iter().enumerate() {
                raw.fsum[i] += c;
                raw.esum[i] += e[h] * c;
                let (ix, iy) = (i % nx, i / nx);
                if w.contains(ix, iy) {
                    raw.near[w.offset + (iy - w.iy0) * w.width() + (ix - w.ix0)] = c;
                } else {
                    raw.tail[i] += e[h] * c;
                    raw.tile[slot[far.tile_of[i] as usize]] += e[h] * c;
                }
            }
        }
        raw
    }
}

impl Coupling {
    /// Exact C-13 view factors for gaps d + sag_s * shape_i, in the configured layout.
    pub fn new(cfg: &PlantConfig, geo: &Geometry, sag_s: f64) -> Self {
        let n = cfg.n_elements();
        let fv = |h: usize, i: usize| {
            let z = cfg.heaters.gap_m + sag_s * geo.sag_shape[i];
            parallel_rect(&geo.element(i), &geo.heaters[h], z)
        };
        if cfg.solver.coupling_radius_m > 0.0 {
            let layout = SparseLayout::new(cfg, geo);
            let raw = layout.raw(geo, &cfg.heater_emissivity_factors(), fv);
            return Self::from_sparse(cfg, geo, layout, &raw);
        }
        let mut f = vec![0.0; n * cfg.n_heaters()];
        for h in 0..cfg.n_heaters() {
            for i in 0..n {
                f[h * n + i] = fv(h, i);
            }
        }
        Self::from_view_factors(cfg, geo, f)
    }

    /// Dense layout from heater-major view factors.
    pub fn from_view_factors(cfg: &PlantConfig, geo: &Geometry, f: Vec<f64>) -> Self {
        let n = cfg.n_elements();
        let nh = cfg.n_heaters();
        let mut c = Coupling {
            f: Vec::new(),
            g: vec![0.0; n * nh],
            g_sum: vec![0.0; n],
            loss: vec![0.0; n],
            windows: Vec::new(),
            far: None,
            g_per_f: Self::g_per_f(cfg, geo),
            nx: geo.nx,
        };
        c.refresh(cfg, geo, f);
        c
    }

    fn g_per_f(cfg: &PlantConfig, geo: &Geometry) -> Vec<f64> {
        let kg = cfg.sheet.absorptivity * cfg.heaters.emissivity * SIGMA * cfg.heaters.area_factor * geo.dx * geo.dy;
        cfg.heater_emissivity_factors().iter().map(|e| kg * e).collect()
    }

    /// Sparse layout from its structure and view-factor sums.
    pub(crate) fn from_sparse(cfg: &PlantConfig, geo: &Geometry, layout: SparseLayout, raw: &SparseRaw) -> Self {
        let n = cfg.n_elements();
        let mut c = Coupling {
            f: Vec::new(),
            g: vec![0.0; layout.n_near()],
            g_sum: vec![0.0; n],
            loss: vec![0.0; n],
            windows: layout.windows,
            far: Some(layout.far),
            g_per_f: Self::g_per_f(cfg, geo),
            nx: geo.nx,
        };
        c.refresh_sparse(cfg, geo, raw);
        c
    }

    /// True for the dense layout (every pair exact).
    pub fn is_dense(&self) -> bool {
        self.far.is_none()
    }

    /// Sparse coefficients from view-factor sums (the near view factors are kept as `f`).
    #[inline(always)]
    pub(crate) fn refresh_sparse(&mut self, cfg: &PlantConfig, geo: &Geometry, raw: &SparseRaw) {
        let a_i = geo.dx * geo.dy;
        let kg = cfg.sheet.absorptivity * cfg.heaters.emissivity * SIGMA * cfg.heaters.area_factor * a_i;
        let kl = cfg.sheet.absorptivity * SIGMA * a_i;
        for (w, &k) in self.windows.iter().zip(&self.g_per_f) {
            for (g, &fv) in self.g[w.offset..w.offset + w.len()].iter_mut().zip(&raw.near[w.offset..w.offset + w.len()])
            {
                *g = k * fv;
            }
        }
        for ((gs, l), (&fs, &es)) in self.g_sum.iter_mut().zip(self.loss.iter_mut()).zip(raw.fsum.iter().zip(&raw.esum))
        {
            *gs = kg * es;
            *l = kl * (2.0 - fs);
        }
        let far = self.far.as_mut().expect("sparse layout");
        for (gt, &t) in far.g_tail.iter_mut().zip(&raw.tail) {
            *gt = kg * t;
        }
        for t in 0..far.ntx * far.nty {
            let r = far.ptr[t]..far.ptr[t + 1];
            let s: f64 = raw.tile[r.clone()].iter().sum();
            for (w, &v) in far.weight[r.clone()].iter_mut().zip(&raw.tile[r]) {
                *w = if s > 0.0 { v / s } else { 0.0 };
            }
        }
        self.f.clear();
        self.f.extend_from_slice(&raw.near);
    }

    #[inline(always)]
    pub(crate) fn refresh(&mut self, cfg: &PlantConfig, geo: &Geometry, f: Vec<f64>) {
        let n = cfg.n_elements();
        let a_i = geo.dx * geo.dy;
        let alpha = cfg.sheet.absorptivity;
        let kg = alpha * cfg.heaters.emissivity * SIGMA * cfg.heaters.area_factor * a_i;
        // sum_h F_ih accumulates into loss first, then becomes the loss coefficient.
        self.loss.fill(0.0);
        let kl = alpha * SIGMA * a_i;
        if cfg.heaters.emissivity_factor.is_empty() {
            for (fh, gh) in f.chunks_exact(n).zip(self.g.chunks_exact_mut(n)) {
                for ((g, &fv), fs) in gh.iter_mut().zip(fh).zip(self.loss.iter_mut()) {
                    *g = kg * fv;
                    *fs += fv;
                }
            }
            for (l, gs) in self.loss.iter_mut().zip(self.g_sum.iter_mut()) {
                *gs = kg * *l;
                *l = kl * (2.0 - *l);
            }
        } else {
            // Per-heater emissivity: each heater's coefficient scaled by its factor.
            self.g_sum.fill(0.0);
            for ((fh, gh), &e) in f.chunks_exact(n).zip(self.g.chunks_exact_mut(n)).zip(&cfg.heaters.emissivity_factor)
            {
                for (((g, &fv), fs), gs) in gh.iter_mut().zip(fh).zip(self.loss.iter_mut()).zip(self.g_sum.iter_mut()) {
                    *g = kg * e * fv;
                    *fs += fv;
                    *gs += *g;
                }
            }
            for l in self.loss.iter_mut() {
                *l = kl * (2.0 - *l);
            }
        }
        self.f = f;
    }

    /// q_i = sum_h g_eff[h, i] w_h (overwrites q): the radiation absorbed from heaters of
    /// fourth powers w. Heater-major; a window's rows are contiguous runs. `scratch` holds the
    /// tiles' far-field means.
    #[inline(always)]
    pub fn absorb(&self, w: &[f64], q: &mut [f64], scratch: &mut Vec<f64>) {
        q.fill(0.0);
        let (n, nx) = (q.len(), self.nx);
        if self.is_dense() {
            for (gh, &wh) in self.g.chunks_exact(n).zip(w) {
                for (qi, &gv) in q.iter_mut().zip(gh) {
                    *qi += gv * wh;
                }
            }
            return;
        }
        for (win, &wh) in self.windows.iter().zip(w) {
            let wx = win.width();
            if wx == 0 {
                continue;
            }
            let g = &self.g[win.offset..win.offset + win.len()];
            for (iy, gr) in (win.iy0..win.iy1).zip(g.chunks_exact(wx)) {
                let qr = &mut q[iy * nx + win.ix0..iy * nx + win.ix1];
                for (qi, &gv) in qr.iter_mut().zip(gr) {
                    *qi += gv * wh;
                }
            }
        }
        let far = self.far.as_ref().expect("sparse layout");
        if far.heater.is_empty() {
            return;
        }
        scratch.clear();
        for t in 0..far.ntx * far.nty {
            let r = far.ptr[t]..far.ptr[t + 1];
            let mut s = 0.0;
            for (&h, &wt) in far.heater[r.clone()].iter().zip(&far.weight[r]) {
                s += wt * w[h];
            }
            scratch.push(s);
        }
        for ((qi, &gt), &t) in q.iter_mut().zip(&far.g_tail).zip(&far.tile_of) {
            *qi += gt * scratch[t as usize];
        }
    }

    /// Effective coefficient column of heater h over every element: its exact g in its window
    /// (dense: everywhere), `g_tail_i w[t(i), h]` for the far elements.
    pub fn heater_column(&self, h: usize, out: &mut [f64]) {
        let (n, nx) = (out.len(), self.nx);
        if self.is_dense() {
            out.copy_from_slice(&self.g[h * n..(h + 1) * n]);
            return;
        }
        out.fill(0.0);
        let far = self.far.as_ref().expect("sparse layout");
        for t in 0..far.ntx * far.nty {
            let r = far.ptr[t]..far.ptr[t + 1];
            if let Ok(k) = far.heater[r.clone()].binary_search(&h) {
                let wt = far.weight[r.start + k];
                let (x0, y0) = ((t % far.ntx) * far.tx, (t / far.ntx) * far.ty);
                for iy in y0..(y0 + far.ty).min(n / nx) {
                    for ix in x0..(x0 + far.tx).min(nx) {
                        out[iy * nx + ix] = far.g_tail[iy * nx + ix] * wt;
                    }
                }
            }
        }
        let win = self.windows[h];
        if win.width() > 0 {
            let g = &self.g[win.offset..win.offset + win.len()];
            for (iy, gr) in (win.iy0..win.iy1).zip(g.chunks_exact(win.width())) {
                out[iy * nx + win.ix0..iy * nx + win.ix1].copy_from_slice(gr);
            }
        }
    }

    /// Largest and mean share of an element's heater coupling sum_h g that the far field
    /// carries (0 for the dense layout).
    pub fn far_fraction(&self) -> (f64, f64) {
        let Some(far) = &self.far else { return (0.0, 0.0) };
        let (mut mx, mut sum) = (0.0f64, 0.0);
        for (&t, &s) in far.g_tail.iter().zip(&self.g_sum) {
            let v = if s > 0.0 { t / s } else { 0.0 };
            mx = mx.max(v);
            sum += v;
        }
        (mx, sum / self.g_sum.len().max(1) as f64)
    }

    /// Heater-element pairs held exactly (dense: all of them).
    pub fn n_exact_pairs(&self) -> usize {
        self.g.len()
    }

    /// F_{i->h} element-major [element][heater] (for callers and tests); the sparse layout
    /// gives its effective view factors (far pairs from the tile aggregate).
    pub fn view_factors_element_major(&self) -> Vec<f64> {
        let n = self.g_sum.len();
        let nh = self.g_per_f.len();
        let mut out = vec![0.0; n * nh];
        let mut col = vec![0.0; n];
        for h in 0..nh {
            if self.is_dense() {
                col.copy_from_slice(&self.f[h * n..(h + 1) * n]);
            } else {
                self.heater_column(h, &mut col);
                for c in col.iter_mut() {
                    *c /= self.g_per_f[h];
                }
            }
            for i in 0..n {
                out[i * nh + h] = col[i];
            }
        }
        out
    }
}
