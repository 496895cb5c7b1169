"""Camera: uniform fields, NETD, quantisation, ROI construction, zone_means validation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from thermorust.config.plant import PlantConfig
from thermorust.plant.camera import kelvin_to_counts, zone_means, zone_rois
from thermorust.plant.simulated import SimulatedPlant

K = 273.15


@given(t_c=st.floats(-20.0, 350.0) | st.sampled_from([0.75, 46.87, 86.87]))  # (n + 0.5) * 0.04 K ties
@settings(max_examples=40, deadline=None)
def test_uniform_field_zone_means_within_quantisation(t_c: float) -> None:
    cfg = PlantConfig.default().replace(camera={"netd_k": 0.0}, environment={"ambient_c": 21.0})
    p = SimulatedPlant(cfg)
    p.set_state(np.full((20, 30), t_c), np.full(15, 30.0))
    z = p.zone_temperatures()
    assert np.all(np.abs(z - t_c) <= 0.02 + 1e-9)
    # noise-free frame of a uniform field is one count value everywhere on the sheet
    f = p.read_frame()
    assert np.unique(f[24:232]).size == 1
    assert f[24, 0] == kelvin_to_counts(t_c + K)


def test_noise_std_matches_netd() -> None:
    p = SimulatedPlant(seed=9)
    p.set_state(np.full((20, 30), 100.0), np.full(15, 30.0))
    frames = np.stack([p.read_frame() for _ in range(4)]).astype(float) * 0.04
    sheet = frames[:, 24:232, :]
    std = sheet.std()
    expected = np.hypot(0.05, 0.04 / np.sqrt(12))
    assert abs(std - expected) < 0.03 * expected, std
    assert abs(sheet.mean() - (100.0 + K)) < 0.002
    # different frames draw different noise; the same seed and frame index redraw the same
    assert np.count_nonzero(frames[0] != frames[1]) > 0.5 * frames[0].size
    q = SimulatedPlant(seed=9)
    q.set_state(np.full((20, 30), 100.0), np.full(15, 30.0))
    np.testing.assert_array_equal(q.read_frame().astype(float) * 0.04, frames[0])


def test_rois_are_central_60_percent_of_each_zone() -> None:
    rois = zone_rois(PlantConfig.default())
    assert rois.shape == (15, 4)
    heights = rois[:, 1] - rois[:, 0]
    widths = rois[:, 3] - rois[:, 2]
    assert np.all(np.abs(heights - 0.6 * 208 / 5) <= 1) and np.all(np.abs(widths - 0.6 * 320 / 3) <= 1)
    # zone 4 (row 1, col 1) is centred in its cell
    r0, r1, c0, c1 = rois[4]
    assert abs((r0 + r1) / 2 - (24 + 208 * 1.5 / 5)) <= 0.5 and abs((c0 + c1) / 2 - 160) <= 0.5


def test_zone_means_of_a_real_style_frame() -> None:
    frame = np.zeros((256, 320), np.uint16)
    frame[10:20, 30:40] = 10000
    frame[10:20, 40:50] = 10000 | 0xC000  # Mono16 transport: top bits are masked away
    m = zone_means(frame, np.array([[10, 20, 30, 40], [10, 20, 40, 50], [0, 20, 30, 40]]))
    np.testing.assert_allclose(m, [400.0 - K, 400.0 - K, 200.0 - K])


@pytest.mark.parametrize(
    "rois,needle",
    [
        (np.array([[0, 300, 0, 10]]), "rois[0]"),
        (np.array([[5, 5, 0, 10]]), "rois[0]"),
        (np.array([[0, 10, 0, 10], [0, 10, 330, 340]]), "rois[1]"),
        (np.array([[0, 10, -1, 10]]), "rois[0]"),
        (np.zeros((0, 4), np.int64), "rois"),
        (np.zeros((2, 3), np.int64), "rois"),
    ],
)
def test_zone_means_rejects_bad_rois(rois: np.ndarray, needle: str) -> None:
    with pytest.raises(ValueError) as e:
        zone_means(np.zeros((256, 320), np.uint16), rois)
    assert needle in str(e.value)


def test_zone_means_rejects_bad_frames() -> None:
    with pytest.raises(ValueError, match="uint16"):
        zone_means(np.zeros((256, 320), np.float32), np.array([[0, 1, 0, 1]]))
    with pytest.raises(ValueError, match="frame"):
        zone_means(np.zeros((0, 320), np.uint16), np.array([[0, 1, 0, 1]]))
    with pytest.raises(ValueError, match="kelvin_per_count"):
        zone_means(np.zeros((4, 4), np.uint16), np.array([[0, 1, 0, 1]]), 0.0)


def test_counts_to_celsius_agrees_with_zone_means_on_the_plant_scale() -> None:
    from thermorust.plant.camera import counts_to_celsius, zone_means

    cfg = PlantConfig.default().replace(camera={"kelvin_per_count": 0.03})  # 0.02 would saturate Mono14 at 54.5 C
    p = SimulatedPlant(cfg)
    assert p.kelvin_per_count == 0.03
    p.set_state(np.full((20, 30), 120.0), np.full(15, 300.0))
    frame = p.read_frame()
    pixels_c = counts_to_celsius(frame, p.kelvin_per_count)
    r0, r1, c0, c1 = p.rois[0]
    assert float(np.mean(pixels_c[r0:r1, c0:c1], dtype=np.float64)) == pytest.approx(
        zone_means(frame, p.rois, p.kelvin_per_count)[0], abs=1e-4
    )
    assert abs(float(np.mean(pixels_c[r0:r1, c0:c1])) - 120.0) < 0.05
