//! FLIR A35-like radiometric camera: temperature-linear Mono14 counts (kelvin = counts * 0.04),
//! seeded noise and quantisation, and the one zone-averaging function shared with real frames.
//!
//! Noise is counter-based: pixel p of frame f gets a value that depends only on (seed, f, p),
//! so the fast path can draw only the ROI pixels and still produce the exact counts of the
//! full frame. Pixel p takes 16-bit lane p % 4 of a SplitMix64 hash of (frame key, p / 4); 12
//! of those bits index 4096 equiprobable normal quantiles scaled to unit variance, times NETD.
//! Counts = floor(T / 0.04 + 0.5 + noise) in 48.16 fixed point, clamped to Mono14.
//! Zone means sum integer counts, which makes them independent of summation order.
use crate::config::{PlantConfig, KELVIN};
use crate::error::{invalid, Result};

pub const MONO14_MAX: u16 = 0x3FFF;

/// Half-open pixel rectangle rows [row0, row1) x columns [col0, col1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Roi {
    pub row0: usize,
    pub row1: usize,
    pub col0: usize,
    pub col1: usize,
}

impl Roi {
    pub fn n_pixels(&self) -> usize {
        (self.row1 - self.row0) * (self.col1 - self.col0)
    }
}

#[inline]
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

const GOLDEN: u64 = 0x9e37_79b9_7f4a_7c15;
const NOISE_BITS: u32 = 12;
const NOISE_LEN: usize = 1 << NOISE_BITS;
const BACKGROUND: u32 = u32::MAX;
const FIX_BITS: u32 = 16;
const FIX: f64 = (1u64 << FIX_BITS) as f64;

/// Per-frame key of the counter-based generator.
#[inline]
pub fn frame_key(seed: u64, frame: u64) -> u64 {
    mix64(seed ^ mix64(frame.wrapping_add(0x632b_e59b_d9b4_e019)))
}

/// Hash of the 4-pixel block containing pixel p; pixel p uses 16-bit lane p % 4.
#[inline]
fn block_hash(key: u64, p: usize) -> u64 {
    mix64(key.wrapping_add(((p >> 2) as u64).wrapping_mul(GOLDEN)))
}

#[allow(clippy::excessive_precision)] // published coefficients, kept verbatim
/// Acklam's rational approximation of the standard normal quantile (|rel err| < 1.2e-9).
fn norm_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e+01,
        2.209460984245205e+02,
        -2.759285104469687e+02,
        1.383577518672690e+02,
        -3.066479806614716e+01,
        2.506628277459239e+00,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e+01,
        1.615858368580409e+02,
        -1.556989798598866e+02,
        6.680131188771972e+01,
        -1.328068155288572e+01,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e+00,
        -2.549732539343734e+00,
        4.374664141464968e+00,
        2.938163982698783e+00,
    ];
    const D: [f64; 4] = [7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00, 3.754408661907416e+00];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// 4096 equiprobable normal quantiles rescaled to unit variance: 12 bits of hash -> N(0, 1)
/// (tails at +-3.5 sigma), one table lookup per pixel.
pub fn noise_table() -> Vec<f64> {
    let n = 1usize << NOISE_BITS;
    let mut t: Vec<f64> = (0..n).map(|k| norm_quantile((k as f64 + 0.5) / n as f64)).collect();
    let rms = (t.iter().map(|v| v * v).sum::<f64>() / n as f64).sqrt();
    t.iter_mut().for_each(|v| *v /= rms);
    t
}

/// Camera model bound to a plant geometry: pixel -> sheet element map and zone ROIs.
#[derive(Debug, Clone)]
pub struct Camera {
    pub width: usize,
    pub height: usize,
    kelvin_per_count: f64,
    netd_k: f64,
    n_elem: usize,
    /// iy * nx of the sheet row a frame row sees, or BACKGROUND.
    row_base: Vec<u32>,
    /// ix of the sheet column a frame column sees, or BACKGROUND.
    col_ix: Vec<u32>,
    pub rois: Vec<Roi>,
    pub(crate) background_k: f64,
    /// netd / kelvin_per_count times the unit-variance table: noise in counts, 48.16 fixed point.
    noise_counts: Vec<i32>,
}

/// Gathered scaled temperatures of one frame-row segment, keyed by (sheet row, c0, c1).
struct RowBuf {
    key: (u32, usize, usize),
    vals: Vec<i64>,
}

impl RowBuf {
    fn new(width: usize) -> Self {
        RowBuf { key: (u32::MAX - 1, usize::MAX, usize::MAX), vals: Vec::with_capacity(width) }
    }
}

/// Pixel index range [a, b) whose centres (p + 0.5) lie in [lo, hi).
fn centre_range(lo: f64, hi: f64, n: usize) -> (usize, usize) {
    let a = (lo - 0.5).ceil().max(0.0) as usize;
    let b = ((hi - 0.5).ceil().max(0.0) as usize).min(n);
    (a.min(n), b)
}

/// Zone ROIs from the geometry: zones tile the sheet; the ROI is the central fraction of each.
pub fn rois_from_config(cfg: &PlantConfig) -> Result<Vec<Roi>> {
    let c = &cfg.camera;
    let z = &cfg.zones;
    let px_w = c.sheet_right_px - c.sheet_left_px;
    let px_h = c.sheet_bottom_px - c.sheet_top_px;
    let mut rois = Vec::with_capacity(cfg.n_zones());
    for zr in 0..z.rows {
        for zc in 0..z.cols {
            let cx = (zc as f64 + 0.5) / z.cols as f64;
            let cy = (zr as f64 + 0.5) / z.rows as f64;
            let hx = 0.5 * z.roi_fraction_x / z.cols as f64;
            let hy = 0.5 * z.roi_fraction_y / z.rows as f64;
            let (col0, col1) =
                centre_range(c.sheet_left_px + px_w * (cx - hx), c.sheet_left_px + px_w * (cx + hx), c.width_px);
            let (row0, row1) =
                centre_range(c.sheet_top_px + px_h * (cy - hy), c.sheet_top_px + px_h * (cy + hy), c.height_px);
            if col1 <= col0 || row1 <= row0 {
                return Err(invalid(
                    "zones.roi_fraction_x/y",
                    format!("{}/{}", z.roi_fraction_x, z.roi_fraction_y),
                    format!("fractions leaving at least one pixel in zone {} (row {zr}, col {zc})", zr * z.cols + zc),
                ));
            }
            rois.push(Roi { row0, row1, col0, col1 });
        }
    }
    Ok(rois)
}

impl Camera {
    pub fn new(cfg: &PlantConfig) -> Result<Self> {
        let c = &cfg.camera;
        let (nx, ny) = (cfg.sheet.nx, cfg.sheet.ny);
        let px_w = c.sheet_right_px - c.sheet_left_px;
        let px_h = c.sheet_bottom_px - c.sheet_top_px;
        let row_base = (0..c.height_px)
            .map(|r| {
                let fy = (r as f64 + 0.5 - c.sheet_top_px) / px_h;
                if (0.0..1.0).contains(&fy) {
                    (((fy * ny as f64) as usize).min(ny - 1) * nx) as u32
                } else {
                    BACKGROUND
                }
            })
            .collect();
        let col_ix = (0..c.width_px)
            .map(|col| {
                let fx = (col as f64 + 0.5 - c.sheet_left_px) / px_w;
                if (0.0..1.0).contains(&fx) {
                    ((fx * nx as f64) as usize).min(nx - 1) as u32
                } else {
                    BACKGROUND
                }
            })
            .collect();
        let scale = c.netd_k / c.kelvin_per_count;
        Ok(Camera {
            width: c.width_px,
            height: c.height_px,
            kelvin_per_count: c.kelvin_per_count,
            netd_k: c.netd_k,
            n_elem: nx * ny,
            row_base,
            col_ix,
            rois: rois_from_config(cfg)?,
            background_k: cfg.ambient_k(),
            noise_counts: noise_table().into_iter().map(|v| (v * scale * FIX).round() as i32).collect(),
        })
    }

    pub fn netd_k(&self) -> f64 {
        self.netd_k
    }

    /// Element seen by pixel (r, c), or None for background.
    pub fn pixel_element(&self, r: usize, c: usize) -> Option<usize> {
        let (b, ix) = (self.row_base[r], self.col_ix[c]);
        if b == BACKGROUND || ix == BACKGROUND {
            None
        } else {
            Some((b + ix) as usize)
        }
    }

    /// Temperatures in counts + 0.5 (so flooring rounds half up) as 48.16 fixed point,
    /// background last. Fixed point keeps the per-pixel work in integers; 2^-16 count is
    /// 6e-7 K, far below the noise.
    fn scaled(&self, sheet_k: &[f64]) -> Vec<i64> {
        let inv = 1.0 / self.kelvin_per_count;
        let fx = |t: f64| ((t * inv + 0.5) * FIX).round() as i64;
        let mut ts: Vec<i64> = sheet_k.iter().map(|&t| fx(t)).collect();
        ts.push(fx(self.background_k));
        ts
    }

    /// Counts of pixels (r, c0..c1) of the frame with key `key`, passed to `sink` in order.
    /// Pixels come in aligned blocks of 4 sharing one 64-bit hash (16 bits each).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn row_counts(
        &self,
        ts: &[i64],
        key: u64,
        r: usize,
        c0: usize,
        c1: usize,
        row_buf: &mut RowBuf,
        mut sink: impl FnMut(u16),
    ) {
        let rb = self.row_base[r];
        let bg = self.n_elem;
        // Consecutive frame rows usually see the same sheet row: gather its temperatures once.
        if row_buf.key != (rb, c0, c1) {
            row_buf.key = (rb, c0, c1);
            row_buf.vals.clear();
            row_buf.vals.extend(self.col_ix[c0..c1].iter().map(|&ix| {
                if rb == BACKGROUND || ix == BACKGROUND {
                    ts[bg]
                } else {
                    ts[(rb + ix) as usize]
                }
            }));
        }
        let row_buf = &row_buf.vals;
        let noise: &[i32; NOISE_LEN] = self.noise_counts.as_slice().try_into().expect("noise table length");
        let count = |t: i64, h: u64, lane: u32| -> u16 {
            let k = ((h >> (16 * lane)) as usize) & (NOISE_LEN - 1);
            ((t + noise[k] as i64) >> FIX_BITS).clamp(0, MONO14_MAX as i64) as u16
        };
        let mut p = r * self.width + c0;
        let mut vals: &[i64] = row_buf;
        // Leading partial block, then whole blocks of 4 (constant lane shifts), then the tail.
        let lead = ((4 - (p & 3)) & 3).min(vals.len());
        if lead > 0 {
            let h = block_hash(key, p);
            for (j, &t) in vals[..lead].iter().enumerate() {
                sink(count(t, h, ((p + j) & 3) as u32));
            }
            p += lead;
            vals = &vals[lead..];
        }
        let blocks = vals.chunks_exact(4);
        let tail = blocks.remainder();
        for b in blocks {
            let h = block_hash(key, p);
            sink(count(b[0], h, 0));
            sink(count(b[1], h, 1));
            sink(count(b[2], h, 2));
            sink(count(b[3], h, 3));
            p += 4;
        }
        if !tail.is_empty() {
            let h = block_hash(key, p);
            for (j, &t) in tail.iter().enumerate() {
                sink(count(t, h, j as u32));
            }
        }
    }

    /// Sum of the counts of pixels (r, c0..c1): the same counts as `row_counts`, laid out for
    /// SIMD. First the 64-bit hashes of every 4-pixel block the segment touches, then one pass
    /// over pixels reading 16-bit lane (p - 4 b0) of that hash array; with AVX-512 both loops
    /// vectorise (64-bit multiply, gathers). Integer-only, so any vector width or order gives
    /// the same sum.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn row_sum(
        &self,
        ts: &[i64],
        key: u64,
        r: usize,
        c0: usize,
        c1: usize,
        row_buf: &mut RowBuf,
        hashes: &mut Vec<u64>,
    ) -> u64 {
        let rb = self.row_base[r];
        let bg = self.n_elem;
        if row_buf.key != (rb, c0, c1) {
            row_buf.key = (rb, c0, c1);
            row_buf.vals.clear();
            row_buf.vals.extend(self.col_ix[c0..c1].iter().map(|&ix| {
                if rb == BACKGROUND || ix == BACKGROUND {
                    ts[bg]
                } else {
                    ts[(rb + ix) as usize]
                }
            }));
        }
        let vals = &row_buf.vals[..];
        let p0 = r * self.width + c0;
        let b0 = p0 >> 2;
        let nb = ((p0 + vals.len() + 3) >> 2) - b0;
        hashes.clear();
        // Stored little-endian so the u16 view below reads the lanes row_counts uses on any target.
        hashes.extend((0..nb).map(|b| block_hash(key, (b0 + b) << 2).to_le()));
        let hashes = &hashes[..];
        let noise: &[i32; NOISE_LEN] = self.noise_counts.as_slice().try_into().expect("noise table length");
        // SAFETY: u16 view of the same initialised memory (alignment 8 >= 2, 4 u16 per u64):
        // element 4b + i is 16-bit lane i of hash b (after from_le).
        let lanes: &[u16] = unsafe { std::slice::from_raw_parts(hashes.as_ptr() as *const u16, hashes.len() * 4) };
        let lanes = &lanes[p0 & 3..];
        let mut sum: i64 = 0;
        for (&t, &l) in vals.iter().zip(lanes) {
            let k = u16::from_le(l) as usize & (NOISE_LEN - 1);
            sum += ((t + noise[k] as i64) >> FIX_BITS).clamp(0, MONO14_MAX as i64);
        }
        sum as u64
    }

    /// Full frame (row-major, height x width) of sheet temperatures in kelvin.
    pub fn render(&self, sheet_k: &[f64], seed: u64, frame: u64) -> Vec<u16> {
        let key = frame_key(seed, frame);
        let ts = self.scaled(sheet_k);
        let mut f = vec![0u16; self.width * self.height];
        let mut buf = RowBuf::new(self.width);
        for (r, row) in f.chunks_exact_mut(self.width).enumerate() {
            let mut it = row.iter_mut();
            self.row_counts(&ts, key, r, 0, self.width, &mut buf, |c| {
                if let Some(o) = it.next() {
                    *o = c
                }
            });
        }
        f
    }

    /// Zone means (deg C) of the frame `render` would give, drawing only ROI pixels.
    pub fn zone_means_fast(&self, sheet_k: &[f64], seed: u64, frame: u64, out: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512dq")
                && std::arch::is_x86_feature_detected!("avx512vl")
                && std::arch::is_x86_feature_detected!("avx512bw")
            {
                // SAFETY: the CPU supports these AVX-512 subsets (checked above).
                unsafe { self.zone_means_avx512(sheet_k, seed, frame, out) };
                return;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2 (checked above).
                unsafe { self.zone_means_avx2(sheet_k, seed, frame, out) };
                return;
            }
        }
        self.zone_means_kernel(sheet_k, seed, frame, out)
    }

    /// AVX-512DQ has a 64-bit multiply, so the block hashes vectorise 8 at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl,avx512bw,avx2")]
    pub(crate) unsafe fn zone_means_avx512(&self, sheet_k: &[f64], seed: u64, frame: u64, out: &mut [f64]) {
        self.zone_means_kernel(sheet_k, seed, frame, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub(crate) unsafe fn zone_means_avx2(&self, sheet_k: &[f64], seed: u64, frame: u64, out: &mut [f64]) {
        self.zone_means_kernel(sheet_k, seed, frame, out)
    }

    #[inline(always)]
    pub(crate) fn zone_means_kernel(&self, sheet_k: &[f64], seed: u64, frame: u64, out: &mut [f64]) {
        let key = frame_key(seed, frame);
        let ts = self.scaled(sheet_k);
        let mut buf = RowBuf::new(self.width);
        let mut hashes = Vec::with_capacity(self.width / 4 + 2);
        for (roi, o) in self.rois.iter().zip(out.iter_mut()) {
            let mut sum: u64 = 0;
            for r in roi.row0..roi.row1 {
                sum += self.row_sum(&ts, key, r, roi.col0, roi.col1, &mut buf, &mut hashes);
            }
            *o = counts_mean_to_c(sum, roi.n_pixels(), self.kelvin_per_count);
        }
    }

    /// Noise-free zone weights: fraction of zone z's ROI pixels that see element i, and the
    /// fraction that sees the (ambient) background.
    pub fn zone_weights(&self) -> Vec<(Vec<(usize, f64)>, f64)> {
        self.rois
            .iter()
            .map(|roi| {
                let mut w = vec![0usize; self.n_elem];
                let mut bg = 0usize;
                for r in roi.row0..roi.row1 {
                    for c in roi.col0..roi.col1 {
                        match self.pixel_element(r, c) {
                            Some(e) => w[e] += 1,
                            None => bg += 1,
                        }
                    }
                }
                let n = roi.n_pixels() as f64;
                let list = w.iter().enumerate().filter(|(_, &k)| k > 0).map(|(i, &k)| (i, k as f64 / n)).collect();
                (list, bg as f64 / n)
            })
            .collect()
    }
}

#[inline]
fn counts_mean_to_c(sum: u64, n: usize, kelvin_per_count: f64) -> f64 {
    sum as f64 / n as f64 * kelvin_per_count - KELVIN
}

/// The one zone-averaging path for simulated and real frames: mean of each ROI's pixels, deg C.
/// `frame` is row-major height x width Mono14 counts (the top two bits are masked, as a Mono16
/// transport would carry them).
pub fn zone_means(frame: &[u16], height: usize, width: usize, rois: &[Roi], kelvin_per_count: f64) -> Result<Vec<f64>> {
    if height == 0 || width == 0 || frame.len() != height * width {
        return Err(invalid(
            "frame",
            format!("{} pixels for {height} x {width}", frame.len()),
            "non-empty height x width array",
        ));
    }
    if !(kelvin_per_count.is_finite() && kelvin_per_count > 0.0) {
        return Err(invalid("kelvin_per_count", kelvin_per_count, "finite value > 0"));
    }
    if rois.is_empty() {
        return Err(invalid("rois", "[]", "at least one ROI"));
    }
    let mut out = Vec::with_capacity(rois.len());
    for (z, roi) in rois.iter().enumerate() {
        if roi.row0 >= roi.row1 || roi.col0 >= roi.col1 || roi.row1 > height || roi.col1 > width {
            return Err(invalid(
                &format!("rois[{z}]"),
                format!("(row0={}, row1={}, col0={}, col1={})", roi.row0, roi.row1, roi.col0, roi.col1),
                format!("0 <= row0 < row1 <= {height}, 0 <= col0 < col1 <= {width}"),
            ));
        }
        let mut sum: u64 = 0;
        for r in roi.row0..roi.row1 {
            let row = &frame[r * width + roi.col0..r * width + roi.col1];
            sum += row.iter().map(|&c| (c & MONO14_MAX) as u64).sum::<u64>();
        }
        out.push(counts_mean_to_c(sum, roi.n_pixels(), kelvin_per_count));
    }
    Ok(out)
}
