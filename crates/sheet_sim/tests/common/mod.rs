//! Fixtures shared by the integration tests.
use sheet_sim::PlantConfig;

/// 4 columns x 3 rows of heaters at the 16 x 15 bank's pitch and faces (0.025 m elements).
pub fn bank4x3() -> PlantConfig {
    let mut cfg = PlantConfig::default();
    cfg.heaters.rows = 3;
    cfg.heaters.cols = 4;
    cfg.heaters.pitch_x_m = 0.15;
    cfg.heaters.pitch_y_m = 0.1;
    cfg.heaters.face_x_m = 0.122;
    cfg.heaters.face_y_m = 0.06;
    cfg.zones.rows = 3;
    cfg.zones.cols = 4;
    cfg.sheet.length_x_m = 0.6;
    cfg.sheet.width_y_m = 0.3;
    cfg.sheet.nx = 24;
    cfg.sheet.ny = 12;
    cfg
}
