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
        SolverConfig { dt_s: 1.0 }
    }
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
        if self.heaters.power_factor.is_empty() {
            vec![1.0; self.n_heaters()]
        } else {
            self.heaters.power_factor.clone()
        }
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
        if !h.power_factor.is_empty() && h.power_factor.len() != nh {
            return Err(invalid(
                "heaters.power_factor",
                format!("{} values", h.power_factor.len()),
                format!("empty (1.0 for every heater) or one value per heater ({nh})"),
            ));
        }
        for (i, &f) in h.power_factor.iter().enumerate() {
            check_pos(&format!("heaters.power_factor[{i}]"), f, POWER_FACTOR_MAX)?;
        }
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
        Ok(())
    }
}
