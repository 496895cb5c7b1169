//! SSR burst firing: the firmware's schedule (firmware/thermorust_heaters/burst.h, mirrored by
//! python/thermorust/rig/burst.py), and the heat it delivers over an interval of plant time.
use crate::config::PlantConfig;

/// Slots on per window: level/255 of the window, rounded half up (burst.h thr_burst_on_slots).
pub fn on_slots(level: u8, window: u32) -> u32 {
    (level as u32 * window + 127) / 255
}

/// Start of heater h's window in slots (burst.h thr_burst_offset).
pub fn offset(heater: usize, n_heaters: usize, window: u32) -> u32 {
    ((heater as u64 * window as u64) / n_heaters as u64) as u32
}

/// On at `position` of a window with `n_on` on-slots spread evenly (burst.h thr_burst_is_on).
pub fn is_on(position: u32, n_on: u32, window: u32) -> bool {
    (position as u64 + 1) * n_on as u64 / window as u64 > position as u64 * n_on as u64 / window as u64
}

/// SSR state of heater h during slot s (the firmware's apply_outputs).
pub fn heater_on(level: u8, slot: u64, heater: usize, window: u32, n_heaters: usize) -> bool {
    let n = on_slots(level, window);
    let w = window as u64;
    let position = ((slot % w + w - offset(heater, n_heaters, window) as u64) % w) as u32;
    n != 0 && is_on(position, n, window)
}

/// The level the link sends for a command of p watts: the default calibration's linear map
/// p 255 / p_max, rounded half to even (python/thermorust/rig/calibration.py uses round()).
pub fn level_of(p_w: f64, p_max_w: f64) -> u8 {
    (p_w * 255.0 / p_max_w).round_ties_even().clamp(0.0, 255.0) as u8
}

/// Fraction of [t0, t1] (s) heater h's SSR conducts at `level`: every slot overlapping the
/// interval counts with its overlap, so the heat is exact however the steps fall on slots.
pub fn on_fraction(cfg: &PlantConfig, level: u8, heater: usize, t0: f64, t1: f64) -> f64 {
    let b = &cfg.burst;
    let tau = 1.0 / (2.0 * b.mains_hz as f64);
    let nh = cfg.n_heaters();
    if level == 0 || t1 <= t0 {
        return 0.0;
    }
    if level == 255 && on_slots(255, b.window_halfcycles) == b.window_halfcycles {
        return 1.0;
    }
    let s0 = (t0 / tau).floor() as u64;
    let s1 = (t1 / tau).ceil() as u64;
    let mut on = 0.0;
    for s in s0..s1 {
        if heater_on(level, s, heater, b.window_halfcycles, nh) {
            let (a, e) = (s as f64 * tau, (s + 1) as f64 * tau);
            on += e.min(t1) - a.max(t0);
        }
    }
    on / (t1 - t0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Over one window the mean power is the level's share of p_max to within half a slot:
    /// |n/N - L/255| <= 1/(2N); exact n/N by counting the pattern.
    #[test]
    fn mean_power_over_a_window_is_the_levels_share() {
        let mut cfg = PlantConfig::default();
        cfg.burst.enabled = true;
        let n_w = cfg.burst.window_halfcycles;
        let tau = 0.01;
        for level in 0..=255u8 {
            for h in [0, 7, 14] {
                let f = on_fraction(&cfg, level, h, 3.0 * n_w as f64 * tau, 4.0 * n_w as f64 * tau);
                let p = 500.0 * f;
                let count = (0..n_w as u64).filter(|&s| heater_on(level, s, h, n_w, 15)).count() as f64;
                assert!((p - 500.0 * count / n_w as f64).abs() < 1e-9, "level {level} heater {h}");
                assert!((f - level as f64 / 255.0).abs() <= 0.5 / n_w as f64 + 1e-12, "level {level}: {f}");
            }
        }
    }

    #[test]
    fn level_mapping_rounds_like_python() {
        assert_eq!(level_of(0.0, 500.0), 0);
        assert_eq!(level_of(500.0, 500.0), 255);
        // 1 W is 0.51 of a level step: rounds to 1; 0.9 W (0.459) to 0.
        assert_eq!(level_of(1.0, 500.0), 1);
        assert_eq!(level_of(0.9, 500.0), 0);
    }
}
