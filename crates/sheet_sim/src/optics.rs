//! Camera realism (`optics.enabled`): a pinhole camera at a configured pose, so the sheet and
//! its zones appear as quadrilaterals; Gaussian optical blur; the radiometric error of a sheet
//! whose true emissivity differs from the camera's setting; heater radiation reflected by the
//! sheet into the camera. Radiance is taken as sigma T^4 (gray body over the whole band, a
//! simplification of the A35's 7.5-13 um band: see docs/lab-like-plant.md).
//!
//! Pixel (r, c) has its centre at image point (c + 0.5, r + 0.5); the principal point is the
//! image centre. Zone z is the pixels whose centres lie inside the image of zone z's ROI
//! rectangle (the same central fraction of the zone as the ideal camera).
use crate::camera::{frame_key, mix64, noise_table, MONO14_MAX};
use crate::config::{PlantConfig, KELVIN};
use crate::error::{invalid, Result};

const BACKGROUND: u32 = u32::MAX;

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}
fn unit(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

/// Look-at pinhole camera: forward d (towards the target), image right r (the sheet's +x
/// projected onto the image plane), image down b = r x d.
#[derive(Debug, Clone)]
pub struct Pose {
    pub centre: [f64; 3],
    pub d: [f64; 3],
    pub r: [f64; 3],
    pub b: [f64; 3],
    pub f: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Pose {
    pub fn new(cfg: &PlantConfig) -> Result<Self> {
        let o = &cfg.optics;
        let d = unit(sub(o.target_m, o.position_m));
        let xh = [1.0, 0.0, 0.0];
        let rr = sub(xh, [d[0] * d[0], d[0] * d[1], d[0] * d[2]]);
        if dot(rr, rr) < 1e-6 {
            return Err(invalid(
                "optics.position_m",
                format!("{:?}", o.position_m),
                "a view not along the sheet's x axis",
            ));
        }
        let r = unit(rr);
        let b = cross(r, d);
        Ok(Pose {
            centre: o.position_m,
            d,
            r,
            b,
            f: o.focal_px,
            cx: 0.5 * cfg.camera.width_px as f64,
            cy: 0.5 * cfg.camera.height_px as f64,
        })
    }

    /// Image point (column, row) of sheet-centred point (x, y) on the sheet plane.
    pub fn project(&self, x: f64, y: f64) -> [f64; 2] {
        let v = sub([x, y, 0.0], self.centre);
        let z = dot(v, self.d);
        [self.cx + self.f * dot(v, self.r) / z, self.cy + self.f * dot(v, self.b) / z]
    }

    /// Sheet-centred point (x, y) on the plane seen at image point (u, v), if in front.
    pub fn unproject(&self, u: f64, v: f64) -> Option<[f64; 2]> {
        let (a, c) = ((u - self.cx) / self.f, (v - self.cy) / self.f);
        let dir = [0, 1, 2].map(|k| self.d[k] + a * self.r[k] + c * self.b[k]);
        if dir[2] >= 0.0 {
            return None;
        }
        let t = -self.centre[2] / dir[2];
        Some([self.centre[0] + t * dir[0], self.centre[1] + t * dir[1]])
    }
}

/// Centre of pixel (c + 0.5, r + 0.5) inside the convex quadrilateral q (either orientation).
fn inside(q: &[[f64; 2]; 4], u: f64, v: f64) -> bool {
    let mut sign = 0.0;
    for k in 0..4 {
        let (a, b) = (q[k], q[(k + 1) % 4]);
        let c = (b[0] - a[0]) * (v - a[1]) - (b[1] - a[1]) * (u - a[0]);
        if c != 0.0 {
            if sign == 0.0 {
                sign = c.signum();
            } else if c.signum() != sign {
                return false;
            }
        }
    }
    true
}

#[derive(Debug, Clone)]
pub struct Optics {
    pub width: usize,
    pub height: usize,
    pub pose: Pose,
    kelvin_per_count: f64,
    /// Element each pixel sees, or BACKGROUND.
    pixel_elem: Vec<u32>,
    /// Per zone: the image of its ROI rectangle, corners (column, row) in order
    /// (x0,y0), (x1,y0), (x1,y1), (x0,y1) of the sheet.
    pub quads: Vec<[[f64; 2]; 4]>,
    zone_pixels: Vec<Vec<u32>>,
    kernel: Vec<f64>,
    eps_sheet: f64,
    eps_cam: f64,
    bank_fraction: f64,
    jitter_s: f64,
    ta4: f64,
    /// Noise in counts per unit normal, one per table entry.
    noise: Vec<f64>,
}

impl Optics {
    pub fn new(cfg: &PlantConfig) -> Result<Self> {
        let pose = Pose::new(cfg)?;
        let c = &cfg.camera;
        let s = &cfg.sheet;
        let (lx, ly) = (s.length_x_m, s.width_y_m);
        let (dx, dy) = (lx / s.nx as f64, ly / s.ny as f64);
        let mut pixel_elem = vec![BACKGROUND; c.width_px * c.height_px];
        for r in 0..c.height_px {
            for col in 0..c.width_px {
                if let Some([x, y]) = pose.unproject(col as f64 + 0.5, r as f64 + 0.5) {
                    let (xs, ys) = (x + 0.5 * lx, y + 0.5 * ly);
                    if (0.0..lx).contains(&xs) && (0.0..ly).contains(&ys) {
                        let ix = ((xs / dx) as usize).min(s.nx - 1);
                        let iy = ((ys / dy) as usize).min(s.ny - 1);
                        pixel_elem[r * c.width_px + col] = (iy * s.nx + ix) as u32;
                    }
                }
            }
        }
        let z = &cfg.zones;
        let mut quads = Vec::new();
        let mut zone_pixels = Vec::new();
        for zr in 0..z.rows {
            for zc in 0..z.cols {
                let (fx, fy) = ((zc as f64 + 0.5) / z.cols as f64, (zr as f64 + 0.5) / z.rows as f64);
                let (hx, hy) = (0.5 * z.roi_fraction_x / z.cols as f64, 0.5 * z.roi_fraction_y / z.rows as f64);
                let (x0, x1) = (lx * (fx - hx) - 0.5 * lx, lx * (fx + hx) - 0.5 * lx);
                let (y0, y1) = (ly * (fy - hy) - 0.5 * ly, ly * (fy + hy) - 0.5 * ly);
                let q = [pose.project(x0, y0), pose.project(x1, y0), pose.project(x1, y1), pose.project(x0, y1)];
                let mut px = Vec::new();
                for r in 0..c.height_px {
                    for col in 0..c.width_px {
                        if inside(&q, col as f64 + 0.5, r as f64 + 0.5) {
                            px.push((r * c.width_px + col) as u32);
                        }
                    }
                }
                if px.is_empty() {
                    return Err(invalid(
                        "optics",
                        format!("zone {} (row {zr}, col {zc}) at {q:?}", zr * z.cols + zc),
                        "a pose and focal length showing every zone's ROI on at least one pixel",
                    ));
                }
                quads.push(q);
                zone_pixels.push(px);
            }
        }
        let o = &cfg.optics;
        let kernel = if o.blur_sigma_px > 0.0 {
            let rad = (3.0 * o.blur_sigma_px).ceil() as i64;
            let w: Vec<f64> = (-rad..=rad).map(|k| (-0.5 * (k as f64 / o.blur_sigma_px).powi(2)).exp()).collect();
            let sum: f64 = w.iter().sum();
            w.into_iter().map(|v| v / sum).collect()
        } else {
            vec![1.0]
        };
        let scale = c.netd_k / c.kelvin_per_count;
        Ok(Optics {
            width: c.width_px,
            height: c.height_px,
            pose,
            kelvin_per_count: c.kelvin_per_count,
            pixel_elem,
            quads,
            zone_pixels,
            kernel,
            eps_sheet: o.sheet_emissivity,
            eps_cam: o.camera_emissivity,
            bank_fraction: o.bank_reflection_fraction,
            jitter_s: o.frame_jitter_s,
            ta4: cfg.ambient_k().powi(4),
            noise: noise_table().into_iter().map(|v| v * scale).collect(),
        })
    }

    /// How long before the request frame `frame` shows the sheet (uniform in [0, jitter], seeded).
    pub fn frame_age_s(&self, seed: u64, frame: u64) -> f64 {
        if self.jitter_s == 0.0 {
            return 0.0;
        }
        let u = (mix64(frame_key(seed, frame) ^ 0x4a17_7e12) >> 11) as f64 / (1u64 << 53) as f64;
        u * self.jitter_s
    }

    /// Sheet radiance at the lens (T^4 units): emitted eps T^4 plus reflected (1 - eps) of the
    /// surroundings, a share `bank_fraction` of which is the bank's sum(eps_h theta^4)/n; the
    /// background (beyond the sheet) is ambient. Then the Gaussian blur of the optics.
    fn radiance(&self, sheet_k: &[f64], bank4: f64) -> Vec<f64> {
        let refl = self.bank_fraction * bank4 + (1.0 - self.bank_fraction) * self.ta4;
        let e4: Vec<f64> =
            sheet_k.iter().map(|&t| self.eps_sheet * t.powi(4) + (1.0 - self.eps_sheet) * refl).collect();
        let mut w: Vec<f64> =
            self.pixel_elem.iter().map(|&e| if e == BACKGROUND { self.ta4 } else { e4[e as usize] }).collect();
        if self.kernel.len() > 1 {
            w = self.blur(&w);
        }
        w
    }

    /// Separable Gaussian, edges clamped (the lens sees beyond the sensor edge what is at it).
    fn blur(&self, w: &[f64]) -> Vec<f64> {
        let (wd, ht) = (self.width as i64, self.height as i64);
        let rad = (self.kernel.len() / 2) as i64;
        let mut tmp = vec![0.0; w.len()];
        for r in 0..ht {
            for c in 0..wd {
                let mut acc = 0.0;
                for (k, &g) in self.kernel.iter().enumerate() {
                    let cc = (c + k as i64 - rad).clamp(0, wd - 1);
                    acc += g * w[(r * wd + cc) as usize];
                }
                tmp[(r * wd + c) as usize] = acc;
            }
        }
        let mut out = vec![0.0; w.len()];
        for r in 0..ht {
            for c in 0..wd {
                let mut acc = 0.0;
                for (k, &g) in self.kernel.iter().enumerate() {
                    let rr = (r + k as i64 - rad).clamp(0, ht - 1);
                    acc += g * tmp[(rr * wd + c) as usize];
                }
                out[(r * wd + c) as usize] = acc;
            }
        }
        out
    }

    /// The frame in Mono14 counts: the camera inverts its radiometric model with its own
    /// emissivity setting and ambient as reflected temperature, adds NETD noise, quantises.
    pub fn render(&self, sheet_k: &[f64], bank4: f64, seed: u64, frame: u64) -> Vec<u16> {
        let w = self.radiance(sheet_k, bank4);
        let key = frame_key(seed, frame);
        let inv = 1.0 / self.kelvin_per_count;
        let mask = self.noise.len() - 1;
        w.iter()
            .enumerate()
            .map(|(p, &wv)| {
                let t4 = ((wv - (1.0 - self.eps_cam) * self.ta4) / self.eps_cam).max(0.0);
                let n = self.noise[(mix64(key ^ (p as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)) as usize) & mask];
                (t4.sqrt().sqrt() * inv + 0.5 + n).floor().clamp(0.0, MONO14_MAX as f64) as u16
            })
            .collect()
    }

    /// Zone means (deg C) of a frame: mean counts over each zone's quadrilateral.
    pub fn zone_means(&self, frame: &[u16], out: &mut [f64]) {
        for (px, o) in self.zone_pixels.iter().zip(out.iter_mut()) {
            let sum: u64 = px.iter().map(|&p| frame[p as usize] as u64).sum();
            *o = sum as f64 / px.len() as f64 * self.kelvin_per_count - KELVIN;
        }
    }

    /// Pixels of zone z (row-major indices), for tests and callers building masks.
    pub fn zone_pixels(&self, z: usize) -> &[u32] {
        &self.zone_pixels[z]
    }

    /// Element seen by pixel (r, c), or None for background.
    pub fn pixel_element(&self, r: usize, c: usize) -> Option<usize> {
        let e = self.pixel_elem[r * self.width + c];
        (e != BACKGROUND).then_some(e as usize)
    }
}
