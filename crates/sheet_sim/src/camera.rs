//! FLIR A35-like radiometric camera: temperature-linear Mono14 counts (kelvin = counts * 0.04),
//! seeded noise and quantisation, and the one zone-averaging function shared with real frames.
//!
//! Noise is counter-based: pixel p of frame f gets a value that depends only on (seed, f, p),
//! so the fast path can draw only the ROI pixels and still produce the exact counts of the
//! full frame. Zone means sum integer counts, which makes them independent of summation order.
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
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Per-frame key of the counter-based generator.
#[inline]
pub fn frame_key(seed: u64, frame: u64) -> u64 {
    mix64(seed ^ mix64(frame.wrapping_add(0x632b_e59b_d9b4_e019)))
}

/// Standard-normal-like deviate of one pixel: Irwin-Hall sum of four 16-bit uniforms from one
/// 64-bit hash (mean 0, variance 1 exactly, tails bounded at +-3.46; cheap and branch-free).
#[inline]
pub fn pixel_noise(key: u64, pixel: u64) -> f64 {
    let h = mix64(key.wrapping_add(pixel.wrapping_mul(0x9e37_79b9_7f4a_7c15)));
    let s = (h & 0xffff) + ((h >> 16) & 0xffff) + ((h >> 32) & 0xffff) + (h >> 48);
    // sum of 4 discrete uniforms on {0..65535}: mean 2*65535, variance 4*(65536^2-1)/12
    const MEAN: f64 = 2.0 * 65535.0;
    const INV_STD: f64 = 1.0 / 37837.23345346681; // sqrt(4*(65536^2-1)/12)
    (s as f64 - MEAN) * INV_STD
}

#[inline]
fn to_counts(kelvin: f64, inv_kpc: f64) -> u16 {
    let c = (kelvin * inv_kpc).round();
    if c <= 0.0 {
        0
    } else if c >= MONO14_MAX as f64 {
        MONO14_MAX
    } else {
        c as u16
    }
}

/// Camera model bound to a plant geometry: pixel -> sheet element map and zone ROIs.
#[derive(Debug, Clone)]
pub struct Camera {
    pub width: usize,
    pub height: usize,
    kelvin_per_count: f64,
    netd_k: f64,
    /// Sheet element seen by each pixel (row-major frame), or None for background.
    pixel_elem: Vec<Option<u32>>,
    pub rois: Vec<Roi>,
    background_k: f64,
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
            let (col0, col1) = centre_range(c.sheet_left_px + px_w * (cx - hx), c.sheet_left_px + px_w * (cx + hx), c.width_px);
            let (row0, row1) = centre_range(c.sheet_top_px + px_h * (cy - hy), c.sheet_top_px + px_h * (cy + hy), c.height_px);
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
        let mut pixel_elem = vec![None; c.width_px * c.height_px];
        let px_w = c.sheet_right_px - c.sheet_left_px;
        let px_h = c.sheet_bottom_px - c.sheet_top_px;
        for r in 0..c.height_px {
            let fy = (r as f64 + 0.5 - c.sheet_top_px) / px_h;
            if !(0.0..1.0).contains(&fy) {
                continue;
            }
            let iy = ((fy * ny as f64) as usize).min(ny - 1);
            for col in 0..c.width_px {
                let fx = (col as f64 + 0.5 - c.sheet_left_px) / px_w;
                if !(0.0..1.0).contains(&fx) {
                    continue;
                }
                let ix = ((fx * nx as f64) as usize).min(nx - 1);
                pixel_elem[r * c.width_px + col] = Some((iy * nx + ix) as u32);
            }
        }
        Ok(Camera {
            width: c.width_px,
            height: c.height_px,
            kelvin_per_count: c.kelvin_per_count,
            netd_k: c.netd_k,
            pixel_elem,
            rois: rois_from_config(cfg)?,
            background_k: cfg.ambient_k(),
        })
    }

    #[inline]
    fn pixel_counts(&self, sheet_k: &[f64], key: u64, p: usize, inv_kpc: f64) -> u16 {
        let t = match self.pixel_elem[p] {
            Some(e) => sheet_k[e as usize],
            None => self.background_k,
        };
        let noisy = if self.netd_k > 0.0 { t + self.netd_k * pixel_noise(key, p as u64) } else { t };
        to_counts(noisy, inv_kpc)
    }

    /// Full frame (row-major, height x width) of sheet temperatures in kelvin.
    pub fn render(&self, sheet_k: &[f64], seed: u64, frame: u64) -> Vec<u16> {
        let key = frame_key(seed, frame);
        let inv = 1.0 / self.kelvin_per_count;
        (0..self.width * self.height).map(|p| self.pixel_counts(sheet_k, key, p, inv)).collect()
    }

    /// Zone means (deg C) of the frame `render` would give, drawing only ROI pixels.
    pub fn zone_means_fast(&self, sheet_k: &[f64], seed: u64, frame: u64, out: &mut [f64]) {
        let key = frame_key(seed, frame);
        let inv = 1.0 / self.kelvin_per_count;
        for (roi, o) in self.rois.iter().zip(out.iter_mut()) {
            let mut sum: u64 = 0;
            for r in roi.row0..roi.row1 {
                let base = r * self.width;
                for p in base + roi.col0..base + roi.col1 {
                    sum += self.pixel_counts(sheet_k, key, p, inv) as u64;
                }
            }
            *o = counts_mean_to_c(sum, roi.n_pixels(), self.kelvin_per_count);
        }
    }

    /// Noise-free zone weights: fraction of zone z's ROI pixels that see element i.
    pub fn zone_weights(&self, n_elem: usize) -> Vec<Vec<(usize, f64)>> {
        self.rois
            .iter()
            .map(|roi| {
                let mut w = vec![0usize; n_elem];
                let mut bg = 0usize;
                for r in roi.row0..roi.row1 {
                    for c in roi.col0..roi.col1 {
                        match self.pixel_elem[r * self.width + c] {
                            Some(e) => w[e as usize] += 1,
                            None => bg += 1,
                        }
                    }
                }
                let n = roi.n_pixels() as f64;
                let _ = bg;
                w.iter().enumerate().filter(|(_, &k)| k > 0).map(|(i, &k)| (i, k as f64 / n)).collect()
            })
            .collect()
    }

    pub fn background_fraction(&self, z: usize) -> f64 {
        let roi = self.rois[z];
        let mut bg = 0usize;
        for r in roi.row0..roi.row1 {
            for c in roi.col0..roi.col1 {
                if self.pixel_elem[r * self.width + c].is_none() {
                    bg += 1;
                }
            }
        }
        bg as f64 / roi.n_pixels() as f64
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
        return Err(invalid("frame", format!("{} pixels for {height} x {width}", frame.len()), "non-empty height x width array"));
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
