"""The light's colour estimated from real photos (DiLiGenT cat and pot1, their drawn strokes).

DiLiGenT's lights are coloured (per photo about R 0.76-0.80, G 0.93-0.96, B 1.24-1.31 of the
mean) and calibrated (``light_intensities.txt``). A photo divided by the mean of its three
intensities keeps that colour; the LS albedo was fitted from photos divided per channel, so it
is neutral, and the estimator should find the calibrated colour (intensity / its mean). A photo
divided per channel has a white light. Tolerances are measured with
``benchmarks/light_diligent.py --colour`` (benchmarks/README.md, "Light colour on real photos").

The photos are among those where the colour comes out right (the benchmark's per-photo table):
cat 002, 010, 011, 024 and pot1 001, 002, 010, 011; and the four where the white fit of a coloured
photo turns the light into a broad white lobe (cat 068, pot1 008, 024, 068), so that a colour
fitted after it was 8-30 % off or refused, which the colour estimated before any lobe and held
through the fits puts right (benchmarks/README.md).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from rgbnwarp.light import estimate_lighting, stroke_pixels
from rgbnwarp.sketch import load as load_sketch

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
sys.path.insert(0, str(BENCH))
from light_diligent import light_colour, load_photo, photo_colour  # noqa: E402

CAT = ("002", "010", "011", "024")
POT1 = ("001", "002", "010", "011")
PHOTOS = [("cat", p) for p in CAT] + [("pot1", p) for p in POT1]

# Largest |estimate - calibrated| over the channels (the colours have mean 1). Measured: cat
# 0.1-0.5 %, where the photos' own colour against the LS albedo (photo_colour) is within 0.4 % of
# the calibrated one; pot1 1.7-2.4 %, where it is 1.1-1.5 % off (pot1's LS albedo is tinted
# against its photos: the divided photos' estimates keep about (1.03, 1.01, 0.96)), and the
# estimate is within 0.6-0.9 % of the photo's own colour.
TOLERANCE = {"cat": 0.01, "pot1": 0.03}
OWN_TOLERANCE = 0.015


def _estimate(data_dir, obj, photo, *, keep_colour, **options):
    albedo, normals, radiance, saturated, light = load_photo(data_dir / obj, photo, keep_colour=keep_colour)
    mask = np.abs(normals).sum(-1) > 0
    hl, mt = stroke_pixels(load_sketch(BENCH / "sketches" / f"{obj}_{photo}.json").light, mask.shape)
    est = estimate_lighting(albedo, normals, radiance, hl, mt, mask=mask, saturated=saturated, **options)
    return est, photo_colour(albedo, normals, radiance, saturated, light)


@pytest.mark.data
@pytest.mark.parametrize("obj, photo", PHOTOS)
def test_the_colour_of_a_photo_that_keeps_it_is_the_calibrated_one(data_dir, obj, photo):
    est, own = _estimate(data_dir, obj, photo, keep_colour=True)
    calibrated = light_colour(data_dir / obj, photo)
    assert np.abs(1.0 - calibrated).max() > 0.2  # a white light would be this far off
    assert est.color is not None, est.diagnostics["light_color"]
    assert est.color.mean() == pytest.approx(1.0, abs=1e-9)
    assert np.abs(est.color - calibrated).max() < TOLERANCE[obj]
    assert np.abs(est.color - own).max() < OWN_TOLERANCE
    # the colour always fitted is the same one (kept here because the data ask for it)
    forced, _ = _estimate(data_dir, obj, photo, keep_colour=True, light_color=True)
    np.testing.assert_allclose(forced.color, est.color, rtol=0, atol=1e-12)


@pytest.mark.data
@pytest.mark.parametrize("obj, photo", [p for p in PHOTOS if p != ("cat", "024")])
def test_with_the_colour_the_ambient_of_a_coloured_photo_is_not_inflated(data_dir, obj, photo):
    # the symptom: a white light on a bluish photo buys the missing blue with ambient
    # (measured 0.33-0.42 in blue, 0.10-0.12 in green, 0 in red, the intensity 0.72-0.76 where
    # the divided photo's is 0.91-0.97; on cat 024 the attached shadows cap the white fit's
    # ambient at 0 and the symptom does not show, hence not here)
    white, _ = _estimate(data_dir, obj, photo, keep_colour=True, light_color=False)
    assert white.color is None
    assert white.ambient[2] > 0.2 and white.ambient[1] > 0.05 and white.ambient[0] < 0.01
    est, _ = _estimate(data_dir, obj, photo, keep_colour=True)
    assert np.all(est.ambient <= 0.005)  # measured <= 0.0004
    # and the intensity is the divided photo's (the light's mean over the channels): measured
    # within 0.3 %
    divided, _ = _estimate(data_dir, obj, photo, keep_colour=False)
    assert est.intensity == pytest.approx(divided.intensity, rel=0.01)


@pytest.mark.data
@pytest.mark.parametrize("photo", CAT)
def test_a_photo_divided_per_channel_has_a_white_light(data_dir, photo):
    est, _ = _estimate(data_dir, "cat", photo, keep_colour=False)
    assert est.color is None or np.abs(est.color - 1.0).max() < 0.01


@pytest.mark.data
@pytest.mark.parametrize("photo", POT1)
def test_pot1_divided_per_channel_keeps_only_its_albedo_tint(data_dir, photo):
    # pot1's LS albedo is tinted against its photos (photo_colour of the divided photos: R up,
    # B down by 1-2 %); the light's colour takes it up (albedo x colour is all the data see):
    # measured 4.0-4.5 % from white, red above and blue below as in the photo's own colour
    est, own = _estimate(data_dir, "pot1", photo, keep_colour=False)
    assert est.color is not None
    assert np.abs(est.color - 1.0).max() < 0.06
    assert np.sign(est.color[0] - 1.0) == np.sign(own[0] - 1.0) == 1.0
    assert np.sign(est.color[2] - 1.0) == np.sign(own[2] - 1.0) == -1.0


BROAD_LOBE = [("cat", "068"), ("pot1", "008"), ("pot1", "024"), ("pot1", "068")]


@pytest.mark.data
@pytest.mark.parametrize("obj, photo", BROAD_LOBE)
def test_a_colour_held_from_the_start_keeps_the_light_from_turning_into_a_broad_white_lobe(data_dir, obj, photo):
    divided, _ = _estimate(data_dir, obj, photo, keep_colour=False)
    # the symptom: white, the light becomes a broad lobe of about half the divided photo's intensity
    # (measured: exponent 1.0-4.2, intensity 0.42-0.63 of the divided photo's), and a colour fitted
    # after it kept that lobe (8-30 % off, or refused on pot1 068)
    white, _ = _estimate(data_dir, obj, photo, keep_colour=True, light_color=False)
    assert white.shininess < 5 and white.intensity < 0.7 * divided.intensity
    est, own = _estimate(data_dir, obj, photo, keep_colour=True)
    lc = est.diagnostics["light_color"]
    assert lc["early"]["held"] is True and lc["early"]["departure"] > 0.1  # measured 15-31 %
    costs = lc["path_costs"]  # the held path won, clearly (measured 0.62-0.93 of the white path's cost)
    assert costs["held from the start"] < 0.95 * costs["white first"]
    assert est.color is not None
    calibrated = light_colour(data_dir / obj, photo)
    # measured 0.3 % (cat), 5.6-6.2 % (pot1, whose LS albedo is tinted: the photo's own colour is
    # 1.8-3.6 % off the calibrated one), against the photo's own 0.6 % and 2.6-4.0 %
    assert np.abs(est.color - calibrated).max() < (0.01 if obj == "cat" else 0.07)
    assert np.abs(est.color - own).max() < (0.01 if obj == "cat" else 0.05)
    # the light is the divided photo's again, with a lobe like its own (measured: intensity within
    # 0.3-3.6 %, exponent 13-182 against 15-196), and no ambient bought with it
    assert est.intensity == pytest.approx(divided.intensity, rel=0.05)
    assert est.shininess > 10
    assert np.all(est.ambient <= 0.005)
