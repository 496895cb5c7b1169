//! The lab's imperfections, each against an independent statement of its physics.
use sheet_sim::config::KELVIN;
use sheet_sim::model::burst;
use sheet_sim::model::heater_steady_k;
use sheet_sim::optics::Pose;
use sheet_sim::{PlantConfig, Simulator};

fn zones_after(cfg: PlantConfig, p: f64, seconds: f64) -> (Simulator, Vec<f64>) {
    let mut sim = Simulator::new(cfg, 0).unwrap();
    sim.apply(&[p; 15]).unwrap();
    sim.advance(seconds).unwrap();
    let t = sim.sheet_k().to_vec();
    let (nx, ny) = (sim.geometry().nx, sim.geometry().ny);
    // Noise-free zone means of the element temperatures (5 x 3 blocks of 4 x 10 elements).
    let mut z = vec![0.0; 15];
    for iy in 0..ny {
        for ix in 0..nx {
            z[(iy * 5 / ny) * 3 + ix * 3 / nx] += t[iy * nx + ix] / 40.0;
        }
    }
    (sim, z)
}

fn clamp_cfg() -> PlantConfig {
    let mut cfg = PlantConfig::default();
    cfg.clamp.enabled = true;
    cfg
}

#[test]
fn clamp_frame_cools_the_edge_zones_and_energy_balances() {
    let (_, free) = zones_after(PlantConfig::default(), 250.0, 1500.0);
    let (sim, held) = zones_after(clamp_cfg(), 250.0, 1500.0);
    // Corner and edge zones lose more than the centre zone (7).
    let d: Vec<f64> = free.iter().zip(&held).map(|(a, b)| a - b).collect();
    for z in [0, 2, 12, 14, 1, 13, 3, 5] {
        assert!(d[z] > 1.0, "zone {z}: {} K lower", d[z]);
        assert!(d[z] > 2.0 * d[7], "zone {z}: {} vs centre {}", d[z], d[7]);
    }
    // The frame warmed, slowly: above ambient, far below the sheet.
    let tf = sim.frame_k();
    assert!(tf > sim.config().ambient_k() + 1.0 && tf < held[7] - 20.0, "frame {tf} K");
    // Energy: sheet stored = all terms in; frame stored = its net.
    let l = sim.ledger();
    let cap = sim.element_capacity();
    let ta = sim.config().ambient_k();
    let stored: f64 = sim.sheet_k().iter().map(|t| (t - ta) * cap).sum();
    let net = l.sheet_radiation + l.sheet_convection + l.sheet_loss + l.sheet_conduction + l.sheet_clamp;
    assert!(((stored - net) / stored).abs() < 1e-6, "{stored} vs {net}");
    let f_stored = (tf - ta) * sim.config().clamp.frame_heat_capacity_j_k;
    assert!(((f_stored - l.frame_net) / f_stored).abs() < 1e-6, "{f_stored} vs {}", l.frame_net);
    assert!(l.sheet_clamp < 0.0);
}

#[test]
fn clamp_steady_state_inverse_holds_its_map() {
    let cfg = clamp_cfg();
    let refs =
        [110.0, 105.0, 100.0, 111.0, 106.0, 101.0, 112.0, 107.0, 102.0, 111.0, 106.0, 101.0, 110.0, 105.0, 100.0];
    let ss = sheet_sim::steady::steady_state(&cfg, &refs).unwrap();
    let mut sim = Simulator::new(cfg, 0).unwrap();
    sim.apply(&ss.powers_w).unwrap();
    sim.advance(20000.0).unwrap();
    for (a, b) in sim.sheet_k().iter().zip(&ss.sheet_k) {
        assert!((a - b).abs() < 0.02, "{a} vs {b}");
    }
}

#[test]
fn edge_convection_and_draught_cool_where_they_blow() {
    let mut cfg = PlantConfig::default();
    cfg.convection.edge_gain = 1.0;
    let (_, free) = zones_after(PlantConfig::default(), 250.0, 1500.0);
    let (_, edge) = zones_after(cfg, 250.0, 1500.0);
    assert!(free[0] - edge[0] > free[7] - edge[7] + 0.5, "{} vs {}", free[0] - edge[0], free[7] - edge[7]);
    let mut cfg = PlantConfig::default();
    cfg.convection.draught_speed_m_s = 0.5;
    let (_, dr) = zones_after(cfg, 250.0, 1500.0);
    // Windward column (x = 0, zone col 0) cools more than the leeward one.
    assert!(free[6] - dr[6] > free[8] - dr[8] + 1.0, "{} vs {}", free[6] - dr[6], free[8] - dr[8]);
}

#[test]
fn heater_loss_factor_shifts_the_steady_temperature() {
    let mut cfg = PlantConfig::default();
    cfg.heaters.loss_factor = (0..15).map(|h| 1.0 + 0.02 * h as f64).collect();
    let mut sim = Simulator::new(cfg.clone(), 0).unwrap();
    sim.apply(&[300.0; 15]).unwrap();
    sim.advance(6000.0).unwrap();
    for h in 0..15 {
        // p = l a(th^4 - Ta^4) + l b(th - Ta): the nominal root at p / l.
        let want = heater_steady_k(&PlantConfig::default(), 300.0 / cfg.heaters.loss_factor[h]);
        assert!((sim.heater_k()[h] - want).abs() < 1e-3, "heater {h}");
    }
}

#[test]
fn heater_emissivity_factor_scales_that_heaters_coupling() {
    let mut cfg = PlantConfig::default();
    cfg.heaters.emissivity_factor = (0..15).map(|h| 0.95 + 0.005 * h as f64).collect();
    let a = Simulator::new(PlantConfig::default(), 0).unwrap();
    let b = Simulator::new(cfg.clone(), 0).unwrap();
    let n = a.n_elements();
    for h in 0..15 {
        for i in (0..n).step_by(37) {
            let (ga, gb) = (a.coupling().g[h * n + i], b.coupling().g[h * n + i]);
            assert!((gb - ga * cfg.heaters.emissivity_factor[h]).abs() <= 1e-15 * ga.abs().max(1e-300));
        }
    }
    for i in 0..n {
        let want: f64 = (0..15).map(|h| b.coupling().g[h * n + i]).sum();
        assert!((b.coupling().g_sum[i] - want).abs() < 1e-12 * want);
    }
}

/// Over whole windows the heat a burst-fired heater receives is p_max x on-slots / N, and the
/// level's share of 500 W to within half a slot.
#[test]
fn burst_firing_delivers_the_levels_share_over_a_window() {
    let mut cfg = PlantConfig::default();
    cfg.burst.enabled = true;
    let window_s = cfg.burst.window_halfcycles as f64 * 0.01;
    for level in [1u8, 37, 100, 128, 200, 254, 255] {
        let mut sim = Simulator::new(cfg.clone(), 0).unwrap();
        let p = level as f64 * 500.0 / 255.0;
        sim.apply(&[p; 15]).unwrap();
        sim.advance(4.0 * window_s).unwrap();
        let n_on = burst::on_slots(level, cfg.burst.window_halfcycles) as f64;
        let want = 15.0 * 500.0 * n_on / cfg.burst.window_halfcycles as f64 * 4.0 * window_s;
        let got = sim.ledger().heater_power;
        assert!((got - want).abs() < 1e-9 * want, "level {level}: {got} vs {want}");
        assert!((got / (15.0 * 4.0 * window_s) - p).abs() <= 250.0 / cfg.burst.window_halfcycles as f64 + 1e-9);
    }
}

/// Camera 0.3 m off-centre in -y at 0.8 m, aimed at the centre: r = x, d = (0, 0.3, -0.8)/n,
/// b = (0, 0.8, 0.3)/n with n = sqrt(0.73). A sheet point (X, Y) maps to
/// u = 160 + f X n / (0.3 (Y + 0.3) + 0.64), v = 128 + f 0.8 Y / (0.3 (Y + 0.3) + 0.64).
#[test]
fn perspective_maps_a_known_corner_to_the_expected_pixel() {
    let mut cfg = PlantConfig::default();
    cfg.optics.enabled = true;
    cfg.optics.position_m = [0.0, -0.3, 0.8];
    cfg.optics.focal_px = 300.0;
    let pose = Pose::new(&cfg).unwrap();
    let n = 0.73f64.sqrt();
    for (x, y) in [(0.375, 0.25), (-0.375, 0.25), (-0.375, -0.25), (0.375, -0.25), (0.1, 0.05)] {
        let den = 0.3 * (y + 0.3) + 0.64;
        let want = [160.0 + 300.0 * x * n / den, 128.0 + 300.0 * 0.8 * y / den];
        let got = pose.project(x, y);
        assert!((got[0] - want[0]).abs() < 1e-9 && (got[1] - want[1]).abs() < 1e-9, "{got:?} vs {want:?}");
        let back = pose.unproject(got[0], got[1]).unwrap();
        assert!((back[0] - x).abs() < 1e-12 && (back[1] - y).abs() < 1e-12);
    }
    // Zone row 0 (y < 0) is nearer the camera than row 4: equal ROI widths image narrower far
    // away, and each quad's far edge is narrower than its near edge (trapezoids).
    let sim = Simulator::new(cfg, 0).unwrap();
    let q = sim.zone_quads();
    let width = |a: [f64; 2], b: [f64; 2]| (b[0] - a[0]).abs();
    assert!(width(q[12][0], q[12][1]) < width(q[0][0], q[0][1]));
    assert!(width(q[0][3], q[0][2]) < width(q[0][0], q[0][1]));
}

fn uniform_zone_reading(cfg: PlantConfig, t_c: f64, heater_c: f64) -> Vec<f64> {
    let mut sim = Simulator::new(cfg, 4).unwrap();
    sim.set_state(&vec![t_c + KELVIN; sim.n_elements()], &[heater_c + KELVIN; 15]).unwrap();
    let mut z = vec![0.0; 15];
    sim.zone_temperatures(&mut z);
    z
}

fn optics_cfg() -> PlantConfig {
    let mut cfg = PlantConfig::default();
    cfg.optics.enabled = true;
    cfg.camera.netd_k = 0.0;
    cfg
}

/// Uniform sheet at T, bank at theta: the camera reads
/// ((eps_s T^4 + (1 - eps_s)(f eps_h theta^4 + (1 - f) Ta^4) - (1 - eps_c) Ta^4) / eps_c)^(1/4).
#[test]
fn emissivity_mismatch_and_reflections_follow_the_radiometric_equation() {
    let (t, th) = (150.0 + KELVIN, 400.0 + KELVIN);
    let ta = 21.0 + KELVIN;
    for (es, ec, f) in [(0.9, 0.95, 0.0), (0.92, 0.92, 0.3), (0.95, 1.0, 0.2)] {
        let mut cfg = optics_cfg();
        cfg.optics.sheet_emissivity = es;
        cfg.optics.camera_emissivity = ec;
        cfg.optics.bank_reflection_fraction = f;
        let refl = f * 0.95 * th.powi(4) + (1.0 - f) * ta.powi(4);
        let w = es * t.powi(4) + (1.0 - es) * refl;
        let want = ((w - (1.0 - ec) * ta.powi(4)) / ec).powf(0.25) - KELVIN;
        for z in uniform_zone_reading(cfg, t - KELVIN, th - KELVIN) {
            // Quantisation to 0.04 K counts: mean within one count.
            assert!((z - want).abs() < 0.04, "eps {es}/{ec} f {f}: {z} vs {want}");
        }
    }
}

#[test]
fn blur_keeps_a_uniform_field_and_spreads_an_edge() {
    let mut cfg = optics_cfg();
    cfg.optics.blur_sigma_px = 2.0;
    // A shorter focal length leaves background all round the sheet's image.
    cfg.optics.focal_px = 250.0;
    for z in uniform_zone_reading(cfg.clone(), 150.0, 21.0) {
        assert!((z - 150.0).abs() < 0.04, "{z}");
    }
    // Sheet image edge: with blur the last sheet column reads below the sheet, the first
    // background column above ambient.
    let mut sharp_cfg = cfg.clone();
    sharp_cfg.optics.blur_sigma_px = 0.0;
    let mut sim = Simulator::new(cfg, 0).unwrap();
    sim.set_state(&vec![150.0 + KELVIN; sim.n_elements()], &[300.0; 15]).unwrap();
    let f = sim.read_frame();
    let sharp = Simulator::new(sharp_cfg, 0).unwrap();
    let o = sharp.optics().unwrap();
    let r = 128;
    let last = (0..o.width).rev().find(|&c| o.pixel_element(r, c).is_some()).unwrap();
    let k = |c: usize| f[r * o.width + c] as f64 * 0.04 - KELVIN;
    assert!(k(last) < 149.0 && k(last) > 21.0, "{}", k(last));
    if last + 1 < o.width {
        assert!(k(last + 1) > 22.0, "{}", k(last + 1));
    }
}

/// The frame shows the sheet `age` seconds back: between the start and end of the last step.
#[test]
fn frame_jitter_shows_an_earlier_sheet() {
    let mut cfg = optics_cfg();
    cfg.optics.frame_jitter_s = 1.0;
    let mut a = Simulator::new(cfg.clone(), 5).unwrap();
    cfg.optics.frame_jitter_s = 0.0;
    let mut b = Simulator::new(cfg, 5).unwrap();
    for s in [&mut a, &mut b] {
        s.apply(&[500.0; 15]).unwrap();
        s.advance(300.0).unwrap();
    }
    let (mut za, mut zb) = (vec![0.0; 15], vec![0.0; 15]);
    let age = a.optics().unwrap().frame_age_s(5, 0);
    a.zone_temperatures(&mut za);
    b.zone_temperatures(&mut zb);
    assert!(age > 0.0 && age < 1.0);
    // Heating at well under 1 K/s: the late frame reads lower, by at most the last step's rise.
    let lower = zb.iter().zip(&za).filter(|(b, a)| *b > *a).count();
    assert!(lower >= 12, "{za:?} vs {zb:?}");
    assert!(zb.iter().zip(&za).all(|(b, a)| (b - a).abs() < 1.0));
}

#[test]
fn load_sheet_resets_only_the_sheet_and_keeps_the_books() {
    let mut cfg = clamp_cfg();
    cfg.sag.enabled = true;
    let mut sim = Simulator::new(cfg, 0).unwrap();
    sim.apply(&[400.0; 15]).unwrap();
    sim.advance(900.0).unwrap();
    let heaters = sim.heater_k().to_vec();
    let (frame, time) = (sim.frame_k(), sim.time_s());
    let ta = sim.config().ambient_k();
    sim.load_sheet();
    assert!(sim.sheet_k().iter().all(|&t| t == ta));
    assert_eq!(sim.heater_k(), &heaters[..]);
    assert_eq!((sim.frame_k(), sim.time_s()), (frame, time));
    assert_eq!(sim.sag_amplitude_m(), 0.0);
    sim.advance(600.0).unwrap();
    let l = sim.ledger();
    let cap = sim.element_capacity();
    let stored: f64 = sim.sheet_k().iter().map(|t| (t - ta) * cap).sum();
    let net =
        l.sheet_radiation + l.sheet_convection + l.sheet_loss + l.sheet_conduction + l.sheet_clamp + l.sheet_exchange;
    assert!(((stored - net) / stored).abs() < 1e-6, "{stored} vs {net}");
}
