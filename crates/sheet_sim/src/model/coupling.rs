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
/// far set). With v_h = theta_h^4, element i of tile t at (dx_i, dy_i) from the tile's centroid
/// receives
///   g_tail[i] V_t + dx_i (sum_h ax[t, h] v_h - ax_tail[t] V_t) + dy_i (likewise in y),
///   V_t = sum_h w[t, h] v_h,
/// with g_tail[i] the exact sum of the element's far coefficients, w the tile's exact far
/// coefficients normalised to 1, and ax, ay the least-squares slopes of each far coefficient
/// over the tile (ax_tail, ay_tail their sums). Exact when the far heaters are equally hot,
/// exact in every tile's total whatever their temperatures (the slope terms sum to zero over
/// the tile), and first-order exact in the position within the tile.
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
    /// Per far pair: slopes of the coefficient over the tile (per m, `Coupling::g` units).
    pub ax: Vec<f64>,
    pub ay: Vec<f64>,
    /// Per tile: the sums of its far pairs' slopes.
    pub ax_tail: Vec<f64>,
    pub ay_tail: Vec<f64>,
    /// Per element: the sum of its far coefficients (same units as `Coupling::g`).
    pub g_tail: Vec<f64>,
    /// Per element: its tile index and its offset (m) from the tile's centroid.
    pub tile_of: Vec<u32>,
    pub dx: Vec<f64>,
    pub dy: Vec<f64>,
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
    /// Sparse layout on a flat sheet under a bank aligned with the element grid: the windows'
    /// view factors as one shifted kernel (`g` is then empty).
    pub kernel: Option<SharedKernel>,
    /// kg * emissivity factor per heater (g = this x F).
    pub(crate) g_per_f: Vec<f64>,
    /// Elements per grid row.
    pub(crate) nx: usize,
}

/// Every heater's view factors on a flat sheet are one function of the element's offset from
/// the heater when the heaters sit on the element grid (same face, pitch a whole number of
/// elements): one small table then serves every window, and stays in the L1 cache.
#[derive(Debug, Clone, PartialEq)]
pub struct SharedKernel {
    /// Row length of the table; F of heater h's window row r, column c is
    /// `f[koff[h] + r * kw + c]`.
    pub kw: usize,
    pub f: Vec<f64>,
    pub koff: Vec<usize>,
}

impl SharedKernel {
    /// The table, if the bank is aligned with the grid (None otherwise).
    fn new(cfg: &PlantConfig, geo: &Geometry, windows: &[Window]) -> Option<Self> {
        let h0 = geo.heaters.first()?;
        let mut shifts = Vec::with_capacity(windows.len());
        for hr in &geo.heaters {
            let (sx, sy) = ((hr.x0 - h0.x0) / geo.dx, (hr.y0 - h0.y0) / geo.dy);
            let (rx, ry) = (sx.round(), sy.round());
            if (sx - rx).abs() > 1e-9 || (sy - ry).abs() > 1e-9 {
                return None;
            }
            shifts.push((rx as isize, ry as isize));
        }
        let live = || windows.iter().zip(&shifts).filter(|(w, _)| !w.is_empty());
        let jx0 = live().map(|(w, s)| w.ix0 as isize - s.0).min()?;
        let jx1 = live().map(|(w, s)| w.ix1 as isize - s.0).max()?;
        let jy0 = live().map(|(w, s)| w.iy0 as isize - s.1).min()?;
        let jy1 = live().map(|(w, s)| w.iy1 as isize - s.1).max()?;
        let kw = (jx1 - jx0) as usize;
        let mut f = Vec::with_capacity(kw * (jy1 - jy0) as usize);
        for jy in jy0..jy1 {
            for jx in jx0..jx1 {
                let (x, y) = (jx as f64 * geo.dx, jy as f64 * geo.dy);
                let e = crate::viewfactor::Rect::new(x, x + geo.dx, y, y + geo.dy);
                f.push(parallel_rect(&e, h0, cfg.heaters.gap_m));
            }
        }
        let koff = windows
            .iter()
            .zip(&shifts)
            .map(|(w, s)| {
                if w.is_empty() {
                    0
                } else {
                    (w.iy0 as isize - s.1 - jy0) as usize * kw + (w.ix0 as isize - s.0 - jx0) as usize
                }
            })
            .collect();
        Some(SharedKernel { kw, f, koff })
    }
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
    /// Per far pair: sum over the tile of e_h F dx_i and e_h F dy_i.
    pub mx: Vec<f64>,
    pub my: Vec<f64>,
}

impl SparseRaw {
    /// Every array as one slice per field, in a fixed order (the sag table interpolates them).
    pub(crate) fn fields_mut(&mut self) -> [&mut Vec<f64>; 7] {
        [&mut self.near, &mut self.fsum, &mut self.esum, &mut self.tail, &mut self.tile, &mut self.mx, &mut self.my]
    }
}

/// Tile side / radius. The far field's error is what its plane per tile misses, so it grows
/// with the tile; its cost is tiles x far heaters x 3. A half: zone errors about 0.02 C at
/// radius 0.375 m on the 48..240 banks (benchmarks/RESULTS.md section 20, session (d)).
pub const TILE_FRACTION: f64 = 0.5;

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
        let tile_of: Vec<u32> = (0..nx * ny).map(|i| (((i / nx) / ty) * ntx + (i % nx) / tx) as u32).collect();
        // offsets from the centroid of the tile's elements (edge tiles may be smaller)
        let (mut dx, mut dy) = (vec![0.0; nx * ny], vec![0.0; nx * ny]);
        for i in 0..nx * ny {
            let (ix, iy) = (i % nx, i / nx);
            let (x0, y0) = ((ix / tx) * tx, (iy / ty) * ty);
            let (wx, wy) = ((x0 + tx).min(nx) - x0, (y0 + ty).min(ny) - y0);
            dx[i] = (ix as f64 - x0 as f64 - 0.5 * (wx as f64 - 1.0)) * geo.dx;
            dy[i] = (iy as f64 - y0 as f64 - 0.5 * (wy as f64 - 1.0)) * geo.dy;
        }
        let np = heater.len();
        let nt = ntx * nty;
        let far = FarField {
            tx,
            ty,
            ntx,
            nty,
            ptr,
            heater,
            weight: vec![0.0; np],
            ax: vec![0.0; np],
            ay: vec![0.0; np],
            ax_tail: vec![0.0; nt],
            ay_tail: vec![0.0; nt],
            g_tail: vec![0.0; nx * ny],
            tile_of,
            dx,
            dy,
        };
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
            mx: vec![0.0; far.heater.len()],
            my: vec![0.0; far.heater.len()],
        };
        // position of heater h in each tile's far list, if far (filled per heater below)
        let n_tiles = far.ntx * far.nty;
        let mut slot = vec![usize::MAX; n_tiles];
        let mut col = vec![0.0; n];
        for (h, w) in self.windows.iter().enumerate() {
            for (i, c) in col.iter_mut().enumerate() {
                *c = fv(h, i);
            }
            for (sl, p) in slot.iter_mut().zip(far.ptr.windows(2)) {
                *sl = far.heater[p[0]..p[1]].binary_search(&h).map_or(usize::MAX, |k| p[0] + k);
            }
            for (i, &c) in col.iter().enumerate() {
                raw.fsum[i] += c;
                raw.esum[i] += e[h] * c;
                let (ix, iy) = (i % nx, i / nx);
                if w.contains(ix, iy) {
                    raw.near[w.offset + (iy - w.iy0) * w.width() + (ix - w.ix0)] = c;
                } else {
                    let k = slot[far.tile_of[i] as usize];
                    raw.tail[i] += e[h] * c;
                    raw.tile[k] += e[h] * c;
                    raw.mx[k] += e[h] * c * far.dx[i];
                    raw.my[k] += e[h] * c * far.dy[i];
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
            // sag moves every element by its own amount: no shared table
            let kernel = if cfg.sag.enabled { None } else { SharedKernel::new(cfg, geo, &layout.windows) };
            let mut c = Self::from_sparse(cfg, geo, layout, &raw);
            if kernel.is_some() {
                c.g = Vec::new();
                c.kernel = kernel;
            }
            return c;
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
            kernel: None,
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
            kernel: None,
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
        for (w, &k) in self.windows.iter().zip(&self.g_per_f).filter(|_| self.kernel.is_none()) {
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
        // per tile: sum dx^2, sum dy^2 over its elements (the slopes' denominators)
        let nt = far.ntx * far.nty;
        let (mut sxx, mut syy) = (vec![0.0; nt], vec![0.0; nt]);
        for ((&t, &x), &y) in far.tile_of.iter().zip(&far.dx).zip(&far.dy) {
            sxx[t as usize] += x * x;
            syy[t as usize] += y * y;
        }
        for t in 0..nt {
            let r = far.ptr[t]..far.ptr[t + 1];
            let s: f64 = raw.tile[r.clone()].iter().sum();
            let (mut axs, mut ays) = (0.0, 0.0);
            for k in r {
                far.weight[k] = if s > 0.0 { raw.tile[k] / s } else { 0.0 };
                far.ax[k] = if sxx[t] > 0.0 { kg * raw.mx[k] / sxx[t] } else { 0.0 };
                far.ay[k] = if syy[t] > 0.0 { kg * raw.my[k] / syy[t] } else { 0.0 };
                axs += far.ax[k];
                ays += far.ay[k];
            }
            far.ax_tail[t] = axs;
            far.ay_tail[t] = ays;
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
        for (h, (win, &wh)) in self.windows.iter().zip(w).enumerate() {
            let wx = win.width();
            if wx == 0 {
                continue;
            }
            match &self.kernel {
                Some(k) => {
                    let wk = self.g_per_f[h] * wh;
                    for (r, iy) in (win.iy0..win.iy1).enumerate() {
                        let fr = &k.f[k.koff[h] + r * k.kw..k.koff[h] + r * k.kw + wx];
                        let qr = &mut q[iy * nx + win.ix0..iy * nx + win.ix1];
                        for (qi, &fv) in qr.iter_mut().zip(fr) {
                            *qi += fv * wk;
                        }
                    }
                }
                None => {
                    let g = &self.g[win.offset..win.offset + win.len()];
                    for (iy, gr) in (win.iy0..win.iy1).zip(g.chunks_exact(wx)) {
                        let qr = &mut q[iy * nx + win.ix0..iy * nx + win.ix1];
                        for (qi, &gv) in qr.iter_mut().zip(gr) {
                            *qi += gv * wh;
                        }
                    }
                }
            }
        }
        let far = self.far.as_ref().expect("sparse layout");
        if far.heater.is_empty() {
            return;
        }
        // per tile: V_t, then the x and y slope coefficients (3 entries per tile)
        scratch.clear();
        for t in 0..far.ntx * far.nty {
            let r = far.ptr[t]..far.ptr[t + 1];
            let (mut v, mut a, mut b) = (0.0, 0.0, 0.0);
            for (((&h, &wt), &ax), &ay) in
                far.heater[r.clone()].iter().zip(&far.weight[r.clone()]).zip(&far.ax[r.clone()]).zip(&far.ay[r])
            {
                let vh = w[h];
                v += wt * vh;
                a += ax * vh;
                b += ay * vh;
            }
            scratch.extend_from_slice(&[v, a - far.ax_tail[t] * v, b - far.ay_tail[t] * v]);
        }
        for ((((qi, &gt), &t), &x), &y) in q.iter_mut().zip(&far.g_tail).zip(&far.tile_of).zip(&far.dx).zip(&far.dy) {
            let c = &scratch[3 * t as usize..3 * t as usize + 3];
            *qi += gt * c[0] + x * c[1] + y * c[2];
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
                let k = r.start + k;
                let wt = far.weight[k];
                let (cx, cy) = (far.ax[k] - far.ax_tail[t] * wt, far.ay[k] - far.ay_tail[t] * wt);
                let (x0, y0) = ((t % far.ntx) * far.tx, (t / far.ntx) * far.ty);
                for iy in y0..(y0 + far.ty).min(n / nx) {
                    for ix in x0..(x0 + far.tx).min(nx) {
                        let i = iy * nx + ix;
                        out[i] = far.g_tail[i] * wt + far.dx[i] * cx + far.dy[i] * cy;
                    }
                }
            }
        }
        let win = self.windows[h];
        let wx = win.width();
        if wx > 0 {
            for (r, iy) in (win.iy0..win.iy1).enumerate() {
                let o = &mut out[iy * nx + win.ix0..iy * nx + win.ix1];
                match &self.kernel {
                    Some(k) => {
                        let fr = &k.f[k.koff[h] + r * k.kw..k.koff[h] + r * k.kw + wx];
                        for (ov, &fv) in o.iter_mut().zip(fr) {
                            *ov = self.g_per_f[h] * fv;
                        }
                    }
                    None => o.copy_from_slice(&self.g[win.offset + r * wx..win.offset + (r + 1) * wx]),
                }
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
        if self.is_dense() {
            self.g.len()
        } else {
            self.windows.iter().map(|w| w.len()).sum()
        }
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
