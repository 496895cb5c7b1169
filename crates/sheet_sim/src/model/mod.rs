//! The sheet + heater bank model of `docs/design.md` (physics), integrated by explicit Euler with
//! a fixed internal step checked against a Gershgorin bound of the linearised dynamics.
//!
//! Files by role: `geometry.rs`, `coupling.rs` (view factors and radiative coefficients),
//! `sag.rs` (sag amplitude and the view-factor table), `stepping.rs` (stability limit, the Euler
//! step and its SIMD dispatch) and `pipeline.rs` (`run_sequence`). The `Simulator` keeps its
//! configuration and everything derived from it private: read them through the accessors.
use crate::camera::Camera;
use crate::config::{PlantConfig, KELVIN};
use crate::error::{check_len, invalid, Result};
use crate::optics::Optics;

pub mod burst;
mod clamp;
mod convection;
mod coupling;
mod geometry;
mod pipeline;
mod sag;
mod stepping;

pub use coupling::Coupling;
pub use coupling::{FarField, Window};
pub use geometry::Geometry;
pub use sag::{sag_amplitude, SagTable, SAG_CHEB_DEGREE};
pub use stepping::{heater_steady_k, stability_limit};

/// Cumulative energies (J) since reset; sign: into the sheet / heaters is positive.
/// `heater_power` is the heat the elements received (command x `heaters.power_factor`).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EnergyLedger {
    pub sheet_radiation: f64,
    pub sheet_convection: f64,
    pub sheet_loss: f64,
    pub sheet_conduction: f64,
    pub heater_power: f64,
    pub heater_loss: f64,
    /// Into the sheet from the clamp frame; into the frame (from the sheet minus its loss).
    pub sheet_clamp: f64,
    pub frame_net: f64,
    /// Energy carried in by new sheets (`load_sheet`: ambient sheet minus the unloaded one).
    pub sheet_exchange: f64,
}

#[derive(Debug, Clone)]
pub struct Simulator {
    cfg: PlantConfig,
    geo: Geometry,
    coupling: Coupling,
    camera: Camera,
    /// Internal step (s), `cfg.solver.dt_s`.
    dt: f64,
    /// Explicit stability limit of this configuration (s).
    dt_limit: f64,
    cap: f64,
    cx: f64,
    cy: f64,
    /// Per-element convective conductance (W/K), `convection.rs`.
    h_conv: Vec<f64>,
    /// Per-element conductance to the clamp frame (W/K), `clamp.rs`; all 0 without a clamp.
    g_clamp: Vec<f64>,
    frame_k: f64,
    /// Per-heater loss factors (reflector losses).
    loss_factor: Vec<f64>,
    optics: Option<Optics>,
    /// Sheet at the start of the last step and that step's length (frame timing jitter).
    t_prev: Vec<f64>,
    last_h: f64,
    ta: f64,
    ta4: f64,
    /// Sheet temperatures (K), row-major [iy][ix].
    t: Vec<f64>,
    /// Heater surface temperatures (K).
    theta: Vec<f64>,
    powers: Vec<f64>,
    /// Heat received per W commanded, per heater (`PlantConfig::heater_power_factors`).
    power_factor: Vec<f64>,
    time: f64,
    sag_s: f64,
    seed: u64,
    frame: u64,
    ledger: EnergyLedger,
    theta4: Vec<f64>,
    q_rad: Vec<f64>,
    q_conv: Vec<f64>,
    q_loss: Vec<f64>,
    q_cond: Vec<f64>,
    q_clamp: Vec<f64>,
    sag_table: Option<SagTable>,
    f_scratch: Vec<f64>,
    /// The sparse coupling's sag table and its scratch sums; the far field's tile means.
    sparse_sag: Option<sag::SparseSagTable>,
    raw_scratch: coupling::SparseRaw,
    far_scratch: Vec<f64>,
}

impl Simulator {
    pub fn new(cfg: PlantConfig, seed: u64) -> Result<Self> {
        cfg.validate()?;
        let geo = Geometry::new(&cfg);
        let coupling = Coupling::new(&cfg, &geo, 0.0);
        let dt_limit = stability_limit(&cfg, &geo, &coupling);
        let dt = cfg.solver.dt_s;
        if dt > dt_limit {
            return Err(invalid(
                "solver.dt_s",
                dt,
                format!("(0, {dt_limit:.6}] s (explicit stability limit of this configuration)"),
            ));
        }
        let camera = Camera::new(&cfg)?;
        let s = &cfg.sheet;
        let a_i = geo.dx * geo.dy;
        let n = cfg.n_elements();
        let nh = cfg.n_heaters();
        let ta = cfg.ambient_k();
        let sag_tabled = cfg.sag.enabled && !cfg.sag.exact_view_factors && cfg.sag.max_m > 0.0;
        Ok(Simulator {
            cap: s.density_kg_m3 * s.specific_heat_j_kgk * s.thickness_m * a_i,
            cx: s.conductivity_w_mk * s.thickness_m * geo.dy / geo.dx,
            cy: s.conductivity_w_mk * s.thickness_m * geo.dx / geo.dy,
            h_conv: convection::conductances(&cfg, &geo),
            g_clamp: clamp::conductances(&cfg, &geo),
            frame_k: ta,
            loss_factor: cfg.heater_loss_factors(),
            optics: if cfg.optics.enabled { Some(Optics::new(&cfg)?) } else { None },
            t_prev: if cfg.optics.enabled && cfg.optics.frame_jitter_s > 0.0 { vec![ta; n] } else { Vec::new() },
            last_h: 0.0,
            ta,
            ta4: ta.powi(4),
            t: vec![ta; n],
            theta: vec![ta; nh],
            powers: vec![0.0; nh],
            power_factor: cfg.heater_power_factors(),
            time: 0.0,
            sag_s: 0.0,
            seed,
            frame: 0,
            ledger: EnergyLedger::default(),
            theta4: vec![0.0; nh],
            q_rad: vec![0.0; n],
            q_conv: vec![0.0; n],
            q_loss: vec![0.0; n],
            q_cond: vec![0.0; n],
            q_clamp: vec![0.0; n],
            sag_table: if sag_tabled && coupling.is_dense() { Some(SagTable::new(&cfg, &geo)) } else { None },
            f_scratch: Vec::new(),
            sparse_sag: if sag_tabled && !coupling.is_dense() {
                Some(sag::SparseSagTable::new(&cfg, &geo, &coupling::SparseLayout::new(&cfg, &geo)))
            } else {
                None
            },
            raw_scratch: coupling::SparseRaw::default(),
            far_scratch: Vec::new(),
            cfg,
            geo,
            coupling,
            camera,
            dt,
            dt_limit,
        })
    }

    /// The validated configuration the simulator was built from.
    pub fn config(&self) -> &PlantConfig {
        &self.cfg
    }
    /// Element grid, heater faces and sag shape.
    pub fn geometry(&self) -> &Geometry {
        &self.geo
    }
    /// The radiative coupling at the current sag.
    pub fn coupling(&self) -> &Coupling {
        &self.coupling
    }
    /// The camera model (frame size, zone regions of interest).
    pub fn camera(&self) -> &Camera {
        &self.camera
    }
    /// Internal integration step (s).
    pub fn dt_s(&self) -> f64 {
        self.dt
    }
    /// Explicit stability limit of this configuration (s); `dt_s() <= stability_limit_s()`.
    pub fn stability_limit_s(&self) -> f64 {
        self.dt_limit
    }
    pub fn n_heaters(&self) -> usize {
        self.theta.len()
    }
    pub fn n_zones(&self) -> usize {
        self.camera.rois.len()
    }
    pub fn n_elements(&self) -> usize {
        self.t.len()
    }
    pub fn time_s(&self) -> f64 {
        self.time
    }
    pub fn sheet_k(&self) -> &[f64] {
        &self.t
    }
    pub fn heater_k(&self) -> &[f64] {
        &self.theta
    }
    /// Commanded electrical powers (W); heater h receives `powers()[h] * power_factors()[h]`.
    pub fn powers(&self) -> &[f64] {
        &self.powers
    }
    pub fn power_factors(&self) -> &[f64] {
        &self.power_factor
    }
    pub fn ledger(&self) -> EnergyLedger {
        self.ledger
    }
    pub fn sag_amplitude_m(&self) -> f64 {
        self.sag_s
    }
    pub fn frame_index(&self) -> u64 {
        self.frame
    }
    /// Per-element convective conductance h_i A_i (W/K), both faces.
    pub fn convective_conductances(&self) -> &[f64] {
        &self.h_conv
    }
    /// Per-element contact conductance to the clamp frame (W/K); zeros without a clamp.
    pub fn clamp_conductances(&self) -> &[f64] {
        &self.g_clamp
    }
    /// Clamp frame temperature (K); ambient without a clamp.
    pub fn frame_k(&self) -> f64 {
        self.frame_k
    }
    /// The realistic camera, when `optics.enabled`.
    pub fn optics(&self) -> Option<&Optics> {
        self.optics.as_ref()
    }
    /// Per-zone quadrilaterals in the image, corners (column, row) in the order (x0,y0),
    /// (x1,y0), (x1,y1), (x0,y1) of the zone's ROI on the sheet: the perspective images with
    /// optics, the ROI rectangles' outlines with the ideal camera.
    pub fn zone_quads(&self) -> Vec<[[f64; 2]; 4]> {
        match &self.optics {
            Some(o) => o.quads.clone(),
            None => self
                .camera
                .rois
                .iter()
                .map(|r| {
                    let (c0, c1, r0, r1) = (r.col0 as f64, r.col1 as f64, r.row0 as f64, r.row1 as f64);
                    [[c0, r0], [c1, r0], [c1, r1], [c0, r1]]
                })
                .collect(),
        }
    }

    /// Per-element heat capacity rho A dz cp (J/K).
    pub fn element_capacity(&self) -> f64 {
        self.cap
    }

    /// Ambient temperature (deg C) the physics currently uses.
    pub fn ambient_c(&self) -> f64 {
        self.ta - KELVIN
    }

    /// Change the ambient (deg C) from now on: convection, radiative losses of sheet and heaters
    /// and the camera's background follow it; the state is untouched and `reset` restores the
    /// configured ambient. The stability limit, computed at the configured ambient, is kept:
    /// it depends on the ambient only through the heaters' hottest temperature, which a colder
    /// shop lowers and a shop within +20 K of the configuration barely raises.
    pub fn set_ambient_c(&mut self, ambient_c: f64) -> Result<()> {
        let base = self.cfg.environment.ambient_c;
        if !(ambient_c.is_finite() && (-50.0..=100.0).contains(&ambient_c) && ambient_c <= base + 20.0) {
            return Err(invalid(
                "ambient_c",
                ambient_c,
                format!("finite value in [-50, min(100, configured ambient {base} + 20)] deg C"),
            ));
        }
        self.set_ambient_k(ambient_c + KELVIN);
        Ok(())
    }

    fn set_ambient_k(&mut self, ta: f64) {
        self.ta = ta;
        self.ta4 = ta.powi(4);
        self.camera.background_k = ta;
    }

    /// Initial state: everything at ambient, heaters off, clock and frame counter at zero.
    pub fn reset(&mut self) {
        self.set_ambient_k(self.cfg.ambient_k());
        self.t.fill(self.ta);
        self.theta.fill(self.ta);
        self.powers.fill(0.0);
        self.time = 0.0;
        self.frame = 0;
        self.ledger = EnergyLedger::default();
        self.frame_k = self.ta;
        self.t_prev.fill(self.ta);
        self.last_h = 0.0;
        if self.sag_s != 0.0 {
            self.sag_s = 0.0;
            self.coupling = Coupling::new(&self.cfg, &self.geo, 0.0);
        }
    }

    /// Production: unload the sheet and clamp a new one at ambient. Heaters, clamp frame, clock
    /// and frame counter carry on; the energy difference goes to `ledger.sheet_exchange`.
    pub fn load_sheet(&mut self) {
        let removed: f64 = self.t.iter().map(|&t| t - self.ta).sum::<f64>() * self.cap;
        self.ledger.sheet_exchange -= removed;
        self.t.fill(self.ta);
        self.t_prev.fill(self.ta);
        self.update_sag();
    }

    /// Set arbitrary state (tests, warm starts). Temperatures in K.
    pub fn set_state(&mut self, sheet_k: &[f64], heater_k: &[f64]) -> Result<()> {
        check_len("sheet_k", sheet_k.len(), self.t.len())?;
        check_len("heater_k", heater_k.len(), self.theta.len())?;
        for (name, v) in sheet_k.iter().map(|v| ("sheet_k", v)).chain(heater_k.iter().map(|v| ("heater_k", v))) {
            if !(v.is_finite() && *v > 0.0 && *v < 5000.0) {
                return Err(invalid(name, v, "finite temperature in (0, 5000) K"));
            }
        }
        self.t.copy_from_slice(sheet_k);
        self.theta.copy_from_slice(heater_k);
        self.update_sag();
        Ok(())
    }

    pub fn validate_powers(&self, p: &[f64]) -> Result<()> {
        check_len("powers_w", p.len(), self.theta.len())?;
        let pmax = self.cfg.heaters.p_max_w;
        for (h, &v) in p.iter().enumerate() {
            if !(v.is_finite() && (0.0..=pmax).contains(&v)) {
                return Err(invalid(&format!("powers_w[{h}]"), v, format!("finite value in [0, {pmax}] W")));
            }
        }
        Ok(())
    }

    pub fn apply(&mut self, p: &[f64]) -> Result<()> {
        self.validate_powers(p)?;
        self.powers.copy_from_slice(p);
        Ok(())
    }

    fn check_seconds(seconds: f64) -> Result<()> {
        if seconds.is_finite() && (0.0..=1e9).contains(&seconds) {
            Ok(())
        } else {
            Err(invalid("seconds", seconds, "finite value in [0, 1e9] s"))
        }
    }

    /// Integrate `seconds` with the current powers: whole internal steps, then one shorter step
    /// for any remainder (never longer than dt, so stability holds).
    pub fn advance(&mut self, seconds: f64) -> Result<()> {
        Self::check_seconds(seconds)?;
        self.advance_unchecked(seconds);
        Ok(())
    }

    /// Capture one camera frame (advances the frame counter).
    pub fn read_frame(&mut self) -> Vec<u16> {
        let f = match &self.optics {
            Some(o) => o.render(&self.frame_sheet(), self.bank4(), self.seed, self.frame),
            None => self.camera.render(&self.t, self.seed, self.frame),
        };
        self.frame += 1;
        f
    }

    /// Zone temperatures (deg C) of a fresh frame, bit-identical to zone_means(read_frame())
    /// (with optics: to the quadrilateral means of that frame).
    pub fn zone_temperatures(&mut self, out: &mut [f64]) {
        match &self.optics {
            Some(o) => {
                let f = o.render(&self.frame_sheet(), self.bank4(), self.seed, self.frame);
                o.zone_means(&f, out);
            }
            None => self.camera.zone_means_fast(&self.t, self.seed, self.frame, out),
        }
        self.frame += 1;
    }

    /// The sheet the next frame shows: with timing jitter, linearly back along the last step
    /// by the frame's age (the jitter is at most one internal step, checked in the config).
    fn frame_sheet(&self) -> std::borrow::Cow<'_, [f64]> {
        let age = self.optics.as_ref().map_or(0.0, |o| o.frame_age_s(self.seed, self.frame));
        if age == 0.0 || self.last_h == 0.0 {
            return std::borrow::Cow::Borrowed(&self.t);
        }
        let w = (age / self.last_h).min(1.0);
        std::borrow::Cow::Owned(self.t.iter().zip(&self.t_prev).map(|(&a, &b)| a + w * (b - a)).collect())
    }

    /// Mean heater radiosity sum(eps_h theta_h^4) / n (K^4) for reflections into the camera.
    fn bank4(&self) -> f64 {
        let e = self.cfg.heaters.emissivity;
        let ef = self.cfg.heater_emissivity_factors();
        self.theta.iter().zip(&ef).map(|(&t, &f)| e * f * t.powi(4)).sum::<f64>() / self.theta.len() as f64
    }
}
