//! Plant configuration: geometry, materials, heaters, zones, sag, camera, solver step.
//! Serialised as JSON with unknown keys rejected; `validate` names any impossible value.
use crate::error::{check_pos, check_range, invalid, Result, SimError};
use serde::{Deserialize, Serialize};

pub const SCHEMA_VERSION: u32 = 1;
pub const KELVIN: f64 = 273.15;
pub const SIGMA: f64 = 5.670374419e-8;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    pub schema_version: u32,
    pub sheet: SheetConfig,
    pub heaters: HeaterConfig,
    pub zones: ZoneConfig,
    pub environment: EnvironmentConfig,
    pub sag: SagConfig,
    pub camera: CameraConfig,
    pub solver: SolverConfig,
    /// Imperfections of a real machine (`docs/lab-like-plant.md`); every one is off by default.
    pub convection: ConvectionConfig,
    pub clamp: ClampConfig,
    pub burst: BurstConfig,
    pub optics: OpticsConfig,
}

/// The paper's Table I sheet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SheetConfig {
    pub length_x_m: f64,
    pub width_y_m: f64,
    pub thickness_m: f64,
    pub nx: usize,
    pub ny: usize,
    pub density_kg_m3: f64,
    pub specific_heat_j_kgk: f64,
    pub conductivity_w_mk: f64,
    /// Gray body: absorptivity = emissivity of the sheet.
    pub absorptivity: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeaterConfig {
    /// Rows along y, columns along x; heater index = row * cols + col.
    pub rows: usize,
    pub cols: usize,
    pub pitch_x_m: f64,
    pub pitch_y_m: f64,
    pub face_x_m: f64,
    pub face_y_m: f64,
    /// Gap heater faces -> flat sheet.
    pub gap_m: f64,
    /// Offset of the bank centre from the sheet centre.
    pub offset_x_m: f64,
    pub offset_y_m: f64,
    /// Effective emissivity heater -> sheet.
    pub emissivity: f64,
    /// Effective radiating area / face area (element + reflector trough); calibrated so the
    /// paper's simulator reference map is reachable with >= 15 % headroom (tests/feasibility).
    pub area_factor: f64,
    pub p_max_w: f64,
    /// Loss model a (theta^4 - Ta^4) + b (theta - Ta), thermal mass C_h: least-squares fit to the
    /// digitised Ceramicx FTE-500 curves by crates/sheet_sim/tools/fit_heater.py.
    pub loss_rad_w_k4: f64,
    pub loss_lin_w_k: f64,
    pub heat_capacity_j_k: f64,
    /// Per-heater spread: the heat element h receives is `power_factor[h]` x the commanded
    /// electrical power (real elements differ by several percent). Empty = 1.0 for every heater;
    /// otherwise one value per heater in (0, POWER_FACTOR_MAX].
    pub power_factor: Vec<f64>,
    /// Per-heater emissivity spread: heater h radiates `emissivity x emissivity_factor[h]`.
    /// Empty = 1.0 each; product must stay in (0, 1].
    pub emissivity_factor: Vec<f64>,
    /// Per-heater reflector/back losses: heater h loses `loss_factor[h]` x the fitted loss.
    /// Empty = 1.0 each; values in [0.5, 3].
    pub loss_factor: Vec<f64>,
}

/// Convection varying over the sheet:
/// `h_i = (h_top + h_bot) (1 + edge_gain exp(-d_i / edge_length)) + 2 h_draught(x_i)`,
/// with d_i the distance to the nearest edge and h_draught the local laminar flat-plate
/// coefficient 0.332 k Pr^(1/3) sqrt(u / (nu x)) of a draught of speed u blowing along +x from
/// the sheet edge x = 0 (both faces). Defaults: uniform (gain 0, u = 0).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ConvectionConfig {
    pub edge_gain: f64,
    pub edge_length_m: f64,
    pub draught_speed_m_s: f64,
    /// Air at the film temperature: conductivity, kinematic viscosity, Prandtl number.
    pub air_conductivity_w_mk: f64,
    pub air_viscosity_m2_s: f64,
    pub air_prandtl: f64,
}

/// A clamp frame holding the sheet's edge strip (`contact_width_m` along all four edges) at the
/// frame temperature through a contact conductance; the frame is one lumped mass losing heat to
/// ambient. Off by default (adiabatic sheet edges).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClampConfig {
    pub enabled: bool,
    pub contact_width_m: f64,
    pub contact_conductance_w_m2k: f64,
    pub frame_heat_capacity_j_k: f64,
    pub frame_loss_w_k: f64,
}

/// SSR burst firing inside the plant: the command becomes a level round(P 255 / p_max) and the
/// heater receives p_max during its on half-cycles of the firmware's schedule
/// (firmware/thermorust_heaters/burst.h). Off by default (continuous power).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BurstConfig {
    pub enabled: bool,
    pub window_halfcycles: u32,
    pub mains_hz: u32,
}

/// Camera realism: a pinhole camera at `position_m` (sheet-centred, z up from the sheet plane)
/// looking at `target_m`, focal length `focal_px`; Gaussian optical blur; the sheet's true
/// emissivity differing from the camera's setting; heater radiation reflected by the sheet
/// into the camera; frame timing jitter. Off by default (the straight-down ideal camera).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OpticsConfig {
    pub enabled: bool,
    pub position_m: [f64; 3],
    pub target_m: [f64; 3],
    pub focal_px: f64,
    /// Standard deviation of the Gaussian point-spread function (px); 0 = sharp.
    pub blur_sigma_px: f64,
    /// Emissivity the camera compensates with (its object-parameter setting).
    pub camera_emissivity: f64,
    /// Emissivity of the sheet in the camera's band; reflectivity = 1 - this.
    pub sheet_emissivity: f64,
    /// Share of the reflected hemisphere the heater bank fills (the rest is at ambient).
    pub bank_reflection_fraction: f64,
    /// The frame shows the sheet up to this long before the request (uniform, seeded).
    pub frame_jitter_s: f64,
}

/// Upper bound of `heaters.power_factor`: far beyond any element tolerance, low enough that the
/// stability limit (computed at p_max x the largest factor) stays meaningful.
pub const POWER_FACTOR_MAX: f64 = 2.0;

/// Zones tile the sheet in a rows x cols grid; zone index = row * cols + col. The camera ROI of
/// a zone is its central roi_fraction_x x roi_fraction_y part.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZoneConfig {
    pub rows: usize,
    pub cols: usize,
    pub roi_fraction_x: f64,
    pub roi_fraction_y: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvironmentConfig {
    pub ambient_c: f64,
    pub h_top_w_m2k: f64,
    pub h_bot_w_m2k: f64,
}

/// Sag d_i = d + s(T_mean) sin(pi x/Lx) sin(pi y/Ly), s = max_m (1 - exp(-(T_mean - Tg)/scale))
/// above the glass transition Tg, 0 below.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SagConfig {
    pub enabled: bool,
    pub max_m: f64,
    pub glass_transition_c: f64,
    pub softening_scale_k: f64,
    /// true: exact C-13 view factors recomputed at every step; false: the same view factors
    /// from a per-pair Chebyshev interpolant in the gap (agrees to ~1e-13, tested; much faster,
    /// timings in `benchmarks/RESULTS.md`).
    pub exact_view_factors: bool,
}

/// FLIR A35-like radiometric camera; the sheet appears in the pixel rectangle
/// [sheet_left_px, sheet_right_px) x [sheet_top_px, sheet_bottom_px) (x along columns).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub width_px: usize,
    pub height_px: usize,
    pub kelvin_per_count: f64,
    pub netd_k: f64,
    pub sheet_left_px: f64,
    pub sheet_right_px: f64,
    pub sheet_top_px: f64,
    pub sheet_bottom_px: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverConfig {
    /// Fixed explicit internal step; must not exceed the stability limit.
    pub dt_s: f64,
    /// 0: dense radiative coupling, every heater-element view factor exact (the default, and
    /// what every shipped plant uses). > 0: sparse coupling; exact pairs within this distance
    /// (m, in the sheet plane) of each heater's face, rounded out to tiles of about half of it,
    /// the far field per tile from exact sums (`docs/design.md` 2.3, "Sparse coupling").
    pub coupling_radius_m: f64,
}

impl Default for PlantConfig {
    fn default() -> Self {
        PlantConfig {
            schema_version: SCHEMA_VERSION,
            sheet: SheetConfig::default(),
            heaters: HeaterConfig::default(),
            zones: ZoneConfig::default(),
            environment: EnvironmentConfig::default(),
            sag: SagConfig::default(),
            camera: CameraConfig::default(),
            solver: SolverConfig::default(),
            convection: ConvectionConfig::default(),
            clamp: ClampConfig::default(),
            burst: BurstConfig::default(),
            optics: OpticsConfig::default(),
        }
    }
}

impl Default for SheetConfig {
    fn default() -> Self {
        SheetConfig {
            length_x_m: 0.75,
            width_y_m: 0.5,
            thickness_m: 0.002,
            nx: 30,
            ny: 20,
            density_kg_m3: 1380.0,
            specific_heat_j_kgk: 1465.0,
            conductivity_w_mk: 0.18,
            absorptivity: 0.8,
        }
    }
}

impl Default for HeaterConfig {
    fn default() -> Self {
        HeaterConfig {
            rows: 5,
            cols: 3,
            pitch_x_m: 0.25,
            pitch_y_m: 0.1,
            face_x_m: 0.245,
            face_y_m: 0.06,
            gap_m: 0.15,
            offset_x_m: 0.0,
            offset_y_m: 0.0,
            emissivity: 0.95,
            area_factor: 1.4,
            p_max_w: 500.0,
            // Fitted to the datasheet curves by tools/fit_heater.py (which reports the fit).
            loss_rad_w_k4: 8.401e-10,
            loss_lin_w_k: 0.3456,
            heat_capacity_j_k: 164.9,
            power_factor: Vec::new(),
            emissivity_factor: Vec::new(),
            loss_factor: Vec::new(),
        }
    }
}

impl Default for ConvectionConfig {
    fn default() -> Self {
        // Air at a 350 K film temperature (Incropera, Fundamentals of Heat and Mass Transfer, Table A.4).
        ConvectionConfig {
            edge_gain: 0.0,
            edge_length_m: 0.05,
            draught_speed_m_s: 0.0,
            air_conductivity_w_mk: 0.030,
            air_viscosity_m2_s: 20.92e-6,
            air_prandtl: 0.700,
        }
    }
}

impl Default for ClampConfig {
    fn default() -> Self {
        ClampConfig {
            enabled: false,
            contact_width_m: 0.02,
            contact_conductance_w_m2k: 200.0,
            frame_heat_capacity_j_k: 4000.0,
            frame_loss_w_k: 1.5,
        }
    }
}

impl Default for BurstConfig {
    fn default() -> Self {
        // The firmware's defaults (protocol.h THR_DEFAULT_WINDOW, 50 Hz mains).
        BurstConfig { enabled: false, window_halfcycles: 255, mains_hz: 50 }
    }
}

impl Default for OpticsConfig {
    fn default() -> Self {
        // Straight down from 0.84 m with the A35's 9 mm lens (25 um pitch: 360 px): the ideal
        // camera's 0.75 m over 320 columns.
        OpticsConfig {
            enabled: false,
            position_m: [0.0, 0.0, 0.84375],
            target_m: [0.0, 0.0, 0.0],
            focal_px: 360.0,
            blur_sigma_px: 0.0,
            camera_emissivity: 1.0,
            sheet_emissivity: 1.0,
            bank_reflection_fraction: 0.0,
            frame_jitter_s: 0.0,
        }
    }
}

impl Default for ZoneConfig {
    fn default() -> Self {
        ZoneConfig { rows: 5, cols: 3, roi_fraction_x: 0.6, roi_fraction_y: 0.6 }
    }
}

impl Default for EnvironmentConfig {
    fn default() -> Self {
        EnvironmentConfig { ambient_c: 21.0, h_top_w_m2k: 5.0, h_bot_w_m2k: 1.0 }
    }
}

impl Default for SagConfig {
    fn default() -> Self {
        SagConfig {
            enabled: false,
            max_m: 0.03,
            glass_transition_c: 80.0,
            softening_scale_k: 40.0,
            exact_view_factors: false,
        }
    }
}

impl Default for CameraConfig {
    fn default() -> Self {
        // 0.75 m over 320 columns; 0.5 m over 208 rows centred in 256.
        CameraConfig {
            width_px: 320,
            height_px: 256,
            kelvin_per_count: 0.04,
            netd_k: 0.05,
            sheet_left_px: 0.0,
            sheet_right_px: 320.0,
            sheet_top_px: 24.0,
            sheet_bottom_px: 232.0,
        }
    }
}

impl Default for SolverConfig {
    fn default() -> Self {
        SolverConfig { dt_s: 1.0, coupling_radius_m: 0.0 }
    }
}

fn per_heater(v: &[f64], n: usize) -> Vec<f64> {
    if v.is_empty() {
        vec![1.0; n]
    } else {
        v.to_vec()
    }
}

/// Empty, or one value per heater each passing `check` (named `key[index]`).
fn check_per_heater(key: &str, v: &[f64], nh: usize, check: impl Fn(&str, f64) -> Result<()>) -> Result<()> {
    if !v.is_empty() && v.len() != nh {
        return Err(invalid(
            key,
            format!("{} values", v.len()),
            format!("empty (1.0 for every heater) or one value per heater ({nh})"),
        ));
    }
    for (i, &f) in v.iter().enumerate() {
        check(&format!("{key}[{i}]"), f)?;
    }
    Ok(())
}

fn check_count(name: &str, v: usize, lo: usize, hi: usize) -> Result<()> {
    if v >= lo && v <= hi {
        Ok(())
    } else {
        Err(invalid(name, v, format!("integer in [{lo}, {hi}]")))
    }
}

impl PlantConfig {
    pub fn from_json(s: &str) -> Result<Self> {
        let c: PlantConfig = serde_json::from_str(s).map_err(|e| SimError::Config(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("config serialises")
    }

    pub fn n_heaters(&self) -> usize {
        self.heaters.rows * self.heaters.cols
    }

    pub fn n_zones(&self) -> usize {
        self.zones.rows * self.zones.cols
    }

    pub fn n_elements(&self) -> usize {
        self.sheet.nx * self.sheet.ny
    }

    /// The heat factor of every heater: `heaters.power_factor`, or 1.0 each when it is empty.
    pub fn heater_power_factors(&self) -> Vec<f64> {
        per_heater(&self.heaters.power_factor, self.n_heaters())
    }

    /// Per-heater emissivity factors (1.0 each when `heaters.emissivity_factor` is empty).
    pub fn heater_emissivity_factors(&self) -> Vec<f64> {
        per_heater(&self.heaters.emissivity_factor, self.n_heaters())
    }

    /// Per-heater loss factors (1.0 each when `heaters.loss_factor` is empty).
    pub fn heater_loss_factors(&self) -> Vec<f64> {
        per_heater(&self.heaters.loss_factor, self.n_heaters())
    }

    pub fn ambient_k(&self) -> f64 {
        self.environment.ambient_c + KELVIN
    }

    /// Every value physically possible and inside the ranges the model is built for.
    pub fn validate(&self) -> Result<()> {
        if self.schema_version != SCHEMA_VERSION {
            return Err(invalid("schema_version", self.schema_version, format!("{SCHEMA_VERSION}")));
        }
        let s = &self.sheet;
        check_pos("sheet.length_x_m", s.length_x_m, 100.0)?;
        check_pos("sheet.width_y_m", s.width_y_m, 100.0)?;
        check_pos("sheet.thickness_m", s.thickness_m, 1.0)?;
        check_count("sheet.nx", s.nx, 1, 2000)?;
        check_count("sheet.ny", s.ny, 1, 2000)?;
        check_pos("sheet.density_kg_m3", s.density_kg_m3, 1e5)?;
        check_pos("sheet.specific_heat_j_kgk", s.specific_heat_j_kgk, 1e5)?;
        check_range("sheet.conductivity_w_mk", s.conductivity_w_mk, 0.0, 1e4)?;
        check_range("sheet.absorptivity", s.absorptivity, 0.0, 1.0)?;
        let h = &self.heaters;
        check_count("heaters.rows", h.rows, 1, 1000)?;
        check_count("heaters.cols", h.cols, 1, 1000)?;
        check_pos("heaters.pitch_x_m", h.pitch_x_m, 100.0)?;
        check_pos("heaters.pitch_y_m", h.pitch_y_m, 100.0)?;
        check_pos("heaters.face_x_m", h.face_x_m, h.pitch_x_m)?;
        check_pos("heaters.face_y_m", h.face_y_m, h.pitch_y_m)?;
        check_pos("heaters.gap_m", h.gap_m, 100.0)?;
        check_range("heaters.offset_x_m", h.offset_x_m, -100.0, 100.0)?;
        check_range("heaters.offset_y_m", h.offset_y_m, -100.0, 100.0)?;
        check_range("heaters.emissivity", h.emissivity, 0.0, 1.0)?;
        check_range("heaters.area_factor", h.area_factor, 0.0, 10.0)?;
        check_pos("heaters.p_max_w", h.p_max_w, 1e6)?;
        check_pos("heaters.loss_rad_w_k4", h.loss_rad_w_k4, 1.0)?;
        check_range("heaters.loss_lin_w_k", h.loss_lin_w_k, 0.0, 1e4)?;
        check_pos("heaters.heat_capacity_j_k", h.heat_capacity_j_k, 1e9)?;
        let nh = h.rows * h.cols;
        check_per_heater("heaters.power_factor", &h.power_factor, nh, |n, f| check_pos(n, f, POWER_FACTOR_MAX))?;
        let e_max = 1.0 / h.emissivity.max(1e-12);
        check_per_heater("heaters.emissivity_factor", &h.emissivity_factor, nh, |n, f| check_pos(n, f, e_max))?;
        check_per_heater("heaters.loss_factor", &h.loss_factor, nh, |n, f| check_range(n, f, 0.5, 3.0))?;
        let z = &self.zones;
        check_count("zones.rows", z.rows, 1, s.ny)?;
        check_count("zones.cols", z.cols, 1, s.nx)?;
        check_pos("zones.roi_fraction_x", z.roi_fraction_x, 1.0)?;
        check_pos("zones.roi_fraction_y", z.roi_fraction_y, 1.0)?;
        let e = &self.environment;
        check_range("environment.ambient_c", e.ambient_c, -50.0, 100.0)?;
        check_range("environment.h_top_w_m2k", e.h_top_w_m2k, 0.0, 1e3)?;
        check_range("environment.h_bot_w_m2k", e.h_bot_w_m2k, 0.0, 1e3)?;
        let g = &self.sag;
        check_range("sag.max_m", g.max_m, 0.0, 100.0)?;
        check_range("sag.glass_transition_c", g.glass_transition_c, -50.0, 1000.0)?;
        check_pos("sag.softening_scale_k", g.softening_scale_k, 1e4)?;
        let c = &self.camera;
        check_count("camera.width_px", c.width_px, 1, 8192)?;
        check_count("camera.height_px", c.height_px, 1, 8192)?;
        check_pos("camera.kelvin_per_count", c.kelvin_per_count, 10.0)?;
        // Noise std up to 1000 counts keeps the fixed-point noise table inside i32.
        check_range("camera.netd_k", c.netd_k, 0.0, (1000.0 * c.kelvin_per_count).min(100.0))?;
        check_range("camera.sheet_left_px", c.sheet_left_px, 0.0, c.width_px as f64)?;
        check_range("camera.sheet_right_px", c.sheet_right_px, c.sheet_left_px + 1.0, c.width_px as f64)?;
        check_range("camera.sheet_top_px", c.sheet_top_px, 0.0, c.height_px as f64)?;
        check_range("camera.sheet_bottom_px", c.sheet_bottom_px, c.sheet_top_px + 1.0, c.height_px as f64)?;
        check_pos("solver.dt_s", self.solver.dt_s, 1e6)?;
        let r = self.solver.coupling_radius_m;
        if r != 0.0 && !(r.is_finite() && r >= h.gap_m && r <= 100.0) {
            return Err(invalid(
                "solver.coupling_radius_m",
                r,
                format!("0 (dense coupling) or a finite value in [heaters.gap_m = {}, 100] m", h.gap_m),
            ));
        }
        let v = &self.convection;
        check_range("convection.edge_gain", v.edge_gain, 0.0, 10.0)?;
        check_pos("convection.edge_length_m", v.edge_length_m, 10.0)?;
        check_range("convection.draught_speed_m_s", v.draught_speed_m_s, 0.0, 20.0)?;
        check_pos("convection.air_conductivity_w_mk", v.air_conductivity_w_mk, 1.0)?;
        check_pos("convection.air_viscosity_m2_s", v.air_viscosity_m2_s, 1e-3)?;
        check_pos("convection.air_prandtl", v.air_prandtl, 10.0)?;
        let k = &self.clamp;
        check_pos("clamp.contact_width_m", k.contact_width_m, 0.5 * s.length_x_m.min(s.width_y_m))?;
        check_range("clamp.contact_conductance_w_m2k", k.contact_conductance_w_m2k, 0.0, 1e5)?;
        check_pos("clamp.frame_heat_capacity_j_k", k.frame_heat_capacity_j_k, 1e9)?;
        check_range("clamp.frame_loss_w_k", k.frame_loss_w_k, 0.0, 1e5)?;
        let b = &self.burst;
        check_count("burst.window_halfcycles", b.window_halfcycles as usize, 10, 2550)?;
        if b.mains_hz != 50 && b.mains_hz != 60 {
            return Err(invalid("burst.mains_hz", b.mains_hz, "50 or 60"));
        }
        let o = &self.optics;
        for (i, (&p, &t)) in o.position_m.iter().zip(&o.target_m).enumerate() {
            check_range(&format!("optics.position_m[{i}]"), p, -100.0, 100.0)?;
            check_range(&format!("optics.target_m[{i}]"), t, -100.0, 100.0)?;
        }
        if o.position_m[2] <= 0.0 || o.target_m[2] != 0.0 {
            return Err(invalid(
                "optics.position_m/target_m",
                format!("{:?} -> {:?}", o.position_m, o.target_m),
                "a camera above the sheet plane (z > 0) aimed at a point on it (target z = 0)",
            ));
        }
        check_pos("optics.focal_px", o.focal_px, 1e5)?;
        check_range("optics.blur_sigma_px", o.blur_sigma_px, 0.0, 20.0)?;
        check_pos("optics.camera_emissivity", o.camera_emissivity, 1.0)?;
        check_pos("optics.sheet_emissivity", o.sheet_emissivity, 1.0)?;
        check_range("optics.bank_reflection_fraction", o.bank_reflection_fraction, 0.0, 1.0)?;
        check_range("optics.frame_jitter_s", o.frame_jitter_s, 0.0, self.solver.dt_s)?;
        Ok(())
    }
}
