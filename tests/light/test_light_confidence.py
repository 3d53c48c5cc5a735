"""The light estimate's confidence (light/confidence.py): figures, and warnings that name the stroke.

Synthetic renders check the figures and each warning's wording; the DiLiGenT photos (``data_dir``)
check the thresholds: no warning on the hand-placed strokes of ``benchmarks/sketches``, and a
warning naming the stroke when it is moved where a user might misplace it (the cases of
``benchmarks/light_confidence.py``).
"""

from __future__ import annotations

import json
import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from rgbnwarp import light as SH
from rgbnwarp.errors import LightingError, RGBNWarpWarning
from rgbnwarp.light import Lighting, estimate_lighting, shade
from rgbnwarp.light import confidence as C
from rgbnwarp.sketch import LightStrokes, load as load_sketch

REPO = Path(__file__).resolve().parents[2]
TRUE = dict(ambient=[0.05, 0.04, 0.06], direction=[0.4, 0.3, 0.8], intensity=0.8, specular=0.5,
            shininess=40.0)


def sphere_scene(size=160, radius=70.0):
    """A glossy sphere rendered under TRUE, its mask, and the light's half vector."""
    yy, xx = np.mgrid[0:size, 0:size].astype(float)
    x, y = (xx - size / 2) / radius, -(yy - size / 2) / radius
    inside = x * x + y * y < 0.98
    n = np.stack([x, y, np.sqrt(np.clip(1 - x * x - y * y, 0, None))], -1)
    n[~inside] = 0.0
    albedo = np.where(inside[..., None], 0.6, 0.0) * np.array([1.0, 0.9, 0.8])
    light = Lighting(**TRUE)
    return albedo, n, shade(albedo, n, light).astype(np.float64), inside, light


def disc(shape, x, y, r):
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    return (xx - x) ** 2 + (yy - y) ** 2 <= r * r


def strokes(albedo, n, light, inside):
    """A highlight disc at the lobe's peak and two midtone bands (masks), as a user draws them."""
    h = light.half_vector
    size = n.shape[0]
    hl = disc(n.shape[:2], size / 2 + 70 * h[0], size / 2 - 70 * h[1], 5) & inside
    dn = n @ light.direction
    band = inside & (dn > 0.3) & (dn < 0.8) & ((n @ h) < 0.9)
    mt0, mt1 = band.copy(), band.copy()
    mt0[:, 80:] = False
    mt1[:, :100] = False
    return hl, mt0, mt1


def estimate(*args, **kw):
    """estimate_lighting with its warnings recorded: (Lighting, [warning texts])."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RGBNWarpWarning)
        est = estimate_lighting(*args, **kw)
    return est, [str(w.message) for w in caught if issubclass(w.category, RGBNWarpWarning)]


# -- synthetic: the figures and the wording ----------------------------------------------


def test_good_strokes_are_confident_and_the_figures_say_why():
    albedo, n, img, inside, light = sphere_scene()
    hl, mt0, mt1 = strokes(albedo, n, light, inside)
    est, said = estimate(albedo, n, img, [hl], [mt0, mt1], mask=inside)
    assert said == []
    conf = est.diagnostics["confidence"]
    assert conf["level"] == "ok" and conf["warnings"] == []
    assert conf["residual_rel"] < 1e-5  # a noiseless render is fitted exactly
    assert [s["stroke"] for s in conf["strokes"]] == ["light.highlight[0]", "light.midtone[0]", "light.midtone[1]"]
    assert all(s["known_share"] == 1.0 for s in conf["strokes"])
    (h,) = conf["highlight"]
    assert h["stroke"] == "light.highlight[0]"
    assert h["peak_angle_deg"] < 2.0 and h["lobe_corr"] > 0.999
    assert C.LOBE_PEAK_MIN < h["lobe_peak_ratio"] < C.LOBE_PEAK_MAX
    assert conf["agreement"]["angle_deg"] < 0.1  # the midtones alone give the same light
    assert conf["midtone"]["ndotl_range"] > C.SHADE_MIN
    assert len(conf["midtone"]["normal_spread_deg"]) == 3
    # the strokes one by one or as one set: the same estimate
    merged = estimate_lighting(albedo, n, img, hl, mt0 | mt1, mask=inside)
    assert merged == est and merged.diagnostics["confidence"]["warnings"] == []


def test_a_highlight_stroke_off_the_object_is_named_and_its_loss_said():
    albedo, n, img, inside, light = sphere_scene()
    hl, mt0, mt1 = strokes(albedo, n, light, inside)
    est, said = estimate(albedo, n, img, [disc(inside.shape, 5, 5, 3)], [mt0, mt1], mask=inside)
    assert est.specular == 0.0
    assert len(said) == 1
    assert said[0].startswith("light.highlight[0]: lies off the object (none of its 29 pixels has a known "
                              "normal), so the estimate has no highlight (k_s 0)")
    assert est.diagnostics["confidence"]["level"] == "low"


def test_a_midtone_stroke_partly_off_the_object_is_named():
    albedo, n, img, inside, light = sphere_scene()
    hl, mt0, mt1 = strokes(albedo, n, light, inside)
    off = disc(inside.shape, 3, 80, 6) | disc(inside.shape, 9, 80, 6)  # mostly outside the sphere
    est, said = estimate(albedo, n, img, [hl], [mt0, off | (mt1 & disc(inside.shape, 12, 80, 4))], mask=inside)
    assert len(said) == 1 and said[0].startswith("light.midtone[1]: ")
    assert "pixels lie off the object (unknown normals); only the rest was used" in said[0]
    share = est.diagnostics["confidence"]["strokes"][2]["known_share"]
    assert share < C.COVER_MIN


def test_midtones_on_one_shade_without_a_highlight_warn():
    albedo, n, img, inside, light = sphere_scene()
    dn = n @ light.direction
    one_shade = inside & (np.abs(dn - 0.6) < 0.01)
    est, said = estimate(albedo, n, img, [], [one_shade], mask=inside)
    assert len(said) == 1 and said[0].startswith("the midtone strokes: cover about one shade (n.l varies by 0.0")
    assert est.diagnostics["confidence"]["midtone"]["ndotl_range"] < 0.03
    # with a highlight stroke the direction comes from the lobe: one shade is no harm, nothing said
    hl, _, _ = strokes(albedo, n, light, inside)
    est, said = estimate(albedo, n, img, [hl], [one_shade], mask=inside)
    assert said == []


def test_merged_strokes_are_named_by_kind_and_warn_false_only_records():
    albedo, n, img, inside, light = sphere_scene()
    hl, mt0, mt1 = strokes(albedo, n, light, inside)
    est, said = estimate(albedo, n, img, disc(inside.shape, 5, 5, 3), mt0 | mt1, mask=inside)
    assert said[0].startswith("the highlight stroke: lies off the object")
    quiet, said = estimate(albedo, n, img, disc(inside.shape, 5, 5, 3), mt0 | mt1, mask=inside, warn=False)
    assert said == [] and SH.confidence_warnings(quiet) == est.diagnostics["confidence"]["warnings"]
    assert SH.confidence_summary(quiet)["level"] == "low"
    assert SH.confidence_warnings(Lighting(**TRUE)) == [] and SH.confidence_summary(Lighting(**TRUE)) is None


def test_stroke_pixels_one_by_one_are_the_union_split():
    light = LightStrokes(highlight=[np.array([[10.0, 10.0], [14.0, 12.0]])],
                         midtone=[np.array([[30.0, 5.0], [30.0, 25.0]]), np.array([[29.0, 20.0], [40.0, 20.0]])],
                         brush_radius=2.0)
    hl, mt = SH.stroke_pixels(light, (40, 50))
    hl1, mt1 = SH.stroke_pixels(light, (40, 50), per_stroke=True)
    assert len(hl1) == 1 and len(mt1) == 2
    np.testing.assert_array_equal(hl1[0], hl)
    np.testing.assert_array_equal(np.union1d(mt1[0], mt1[1]), mt)
    for idx in mt1:
        assert np.all(np.diff(idx) > 0)
    # each stroke's own pixels: the first (vertical at x = 30) does not hold the far end of the second
    assert 20 * 50 + 40 not in set(mt1[0]) and 20 * 50 + 40 in set(mt1[1])
    # the wide-brush path splits the same way
    wide = LightStrokes(highlight=[], midtone=light.midtone, brush_radius=130.0)
    _, mw = SH.stroke_pixels(wide, (40, 50), per_stroke=True)
    np.testing.assert_array_equal(np.union1d(mw[0], mw[1]), SH.stroke_pixels(wide, (40, 50))[1])


# -- DiLiGenT: the thresholds on real photos ------------------------------------------------

SKETCHES = sorted(p.stem for p in (REPO / "benchmarks" / "sketches").glob("*_[0-9][0-9][0-9].json"))


def photo(data_dir, name):
    """(albedo, normals, radiance, saturated, calibrated light, mask, strokes) of a sketched photo."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    from light_diligent import load_photo

    obj, number = name.rsplit("_", 1)
    albedo, normals, radiance, saturated, light = load_photo(data_dir / obj, number)
    mask = np.linalg.norm(normals, axis=-1) > 0
    strokes = load_sketch(REPO / "benchmarks" / "sketches" / f"{name}.json").light
    return albedo, normals, radiance, saturated, light, mask, strokes


def run_strokes(data, highlight, midtone, radius=4.0):
    albedo, normals, radiance, saturated, _, mask, _ = data
    ls = LightStrokes(highlight=highlight, midtone=midtone, brush_radius=radius)
    hl, mt = SH.stroke_pixels(ls, mask.shape, per_stroke=True)
    return estimate(albedo, normals, radiance, hl, mt, mask=mask, saturated=saturated)


def angle(u, v):
    return math.degrees(math.acos(max(-1.0, min(1.0, float(np.dot(u, v))))))


@pytest.mark.parametrize("name", SKETCHES)
def test_no_warning_on_the_hand_placed_strokes(data_dir, name):
    data = photo(data_dir, name)
    est, said = run_strokes(data, data[6].highlight, data[6].midtone, data[6].brush_radius)
    assert said == [], said
    assert est.diagnostics["confidence"]["level"] == "ok"


def moved(data, kind, name=None):
    """The highlight and midtone polylines of one of benchmarks/light_confidence.py's variants."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    from light_confidence import variants

    albedo, normals, _, _, light, mask, st = data
    for vname, vkind, hls, mts in variants(st, mask, normals, albedo, light):
        if vkind == kind and (name is None or vname == name):
            return hls, mts
    raise AssertionError(f"no variant {kind} {name}")


def test_a_highlight_moved_onto_a_white_matte_area_is_named(data_dir):
    # cat 002: the highlight stroke moved from the nose onto the brightest lit matte patch turns the
    # light from 4.7 to 12.6 deg off; cat 010: it leaves the midtones in shadow (refused, naming it)
    data = photo(data_dir, "cat_002")
    good, said = run_strokes(data, data[6].highlight, data[6].midtone)
    assert said == []
    est, said = run_strokes(data, *moved(data, "hl_matte"))
    assert angle(est.direction, data[4]) > angle(good.direction, data[4]) + 5.0
    assert len(said) == 1 and said[0].startswith("light.highlight[0]: does not look like a highlight under "
                                                 "the fitted light")
    assert "matte or white area" in said[0] and "glossy spot" in said[0]
    data = photo(data_dir, "cat_010")
    with pytest.raises(LightingError, match=r"^light.highlight\[0\]: contradicts the midtone strokes: with it "
                       r"the fitted light leaves the midtones in shadow, while they alone show a light at azimuth"):
        run_strokes(data, *moved(data, "hl_matte"))


def test_a_highlight_moved_onto_the_background_says_k_s_is_0(data_dir):
    data = photo(data_dir, "pot1_010")
    est, said = run_strokes(data, *moved(data, "hl_bg"))
    assert est.specular == 0.0
    assert said == [said[0]] and said[0].startswith("light.highlight[0]: lies off the object")
    assert "k_s 0" in said[0]


def test_a_midtone_moved_off_the_object_is_named(data_dir):
    data = photo(data_dir, "cat_010")
    est, said = run_strokes(data, *moved(data, "mt_bg"))
    assert est.diagnostics["confidence"]["strokes"][1]["known"] == 0
    assert said == [said[0]] and said[0].startswith("light.midtone[0]: lies off the object (none of its 346 "
                                                    "pixels has a known normal), so it was not used")


def test_a_highlight_missed_by_10_px_is_refused_or_named(data_dir):
    # cat 002: 10 px down-right of the nose's highlight the fit drops the lobe (k_s 0) and turns the light
    data = photo(data_dir, "cat_002")
    est, said = run_strokes(data, *moved(data, "hl_move", "highlight 10 px dir 4"))
    assert est.specular == 0.0
    assert said and said[0].startswith("light.highlight[0]: shows no highlight under the fitted light")


def test_a_lobe_fitted_beside_the_highlight_is_refused_or_named(data_dir):
    # ball 044: the saturated spot missed by 10 px upward; the fit put a lobe of k_s ~5e92 beside it
    data = photo(data_dir, "ball_044")
    with pytest.raises(LightingError, match=r"^light.highlight\[0\]: the fitted highlight peaks outside it, far "
                       r"brighter than any pixel under it \(its k_s is [0-9.]+e\+\d+\)"):
        run_strokes(data, *moved(data, "hl_move", "highlight 10 px dir 3"))


# -- the front ends: CLI and the editor's problems ------------------------------------------


@pytest.fixture
def cli_files(tmp_path):
    import cv2

    albedo, n, img, inside, light = sphere_scene(120, 50.0)
    np.save(tmp_path / "albedo.npy", albedo.astype(np.float32))
    np.save(tmp_path / "normals.npy", n.astype(np.float32))
    np.save(tmp_path / "shaded.npy", img.astype(np.float32))
    cv2.imwrite(str(tmp_path / "mask.png"), inside.astype(np.uint8) * 255)
    h = light.half_vector
    hx, hy = 60 + 50 * h[0], 60 - 50 * h[1]
    sketch = {"format": "rgbnwarp.sketch", "version": 1,
              "steps": [{"roi": [[20, 20], [60, 20], [60, 100], [20, 100]], "target": [[60, 20], [70, 60], [60, 100]]}],
              "light": {"highlight": [[[hx - 3, hy], [hx + 3, hy]]],
                        # the second midtone stroke starts on the background: half of it is off the sphere
                        "midtone": [[[40, 40], [45, 60], [50, 80]], [[0, 30], [30, 30]]], "brush_radius": 3.0}}
    (tmp_path / "sketch.json").write_text(json.dumps(sketch))
    inputs = ["--albedo", str(tmp_path / "albedo.npy"), "--normals", str(tmp_path / "normals.npy"),
              "--shaded", str(tmp_path / "shaded.npy"), "--mask", str(tmp_path / "mask.png"),
              "--sketch", str(tmp_path / "sketch.json")]
    return tmp_path, inputs, (hx, hy)


def test_the_cli_prints_the_warning_that_names_the_stroke(cli_files, capsys):
    from rgbnwarp.apps.cli import main

    tmp, inputs, _ = cli_files
    assert main(["estimate-light", *inputs]) == 0
    cap = capsys.readouterr()
    said = "rgbnwarp: warning: light.midtone[1]: "
    assert said in cap.err and "pixels lie off the object" in cap.err
    assert "confidence        low" in cap.out
    assert main(["estimate-light", *inputs, "--json"]) == 0
    cap = capsys.readouterr()
    data = json.loads(cap.out)
    assert data["warnings"] and data["warnings"][0].startswith("light.midtone[1]: ")
    assert data["diagnostics"]["confidence"]["level"] == "low"
    (tmp / "light.json").write_text(cap.out)
    assert Lighting.load(tmp / "light.json").specular > 0  # what --json writes is read back
    assert main(["warp", *inputs, "--out", str(tmp / "out")]) == 0
    err = capsys.readouterr().err
    assert err.count(said) == 1
    report = json.loads((tmp / "out" / "report.json").read_text())
    assert report["light_confidence"]["level"] == "low"
    assert report["light_confidence"]["warnings"][0].startswith("light.midtone[1]: ")


def test_the_editor_lists_the_warning_as_a_problem(tmp_path):
    import cv2

    sys.path.insert(0, str(REPO / "tests" / "apps"))  # (a test module, not a package)
    from test_server import H, TOKEN, lit_sketch, sphere_rgbn

    from rgbnwarp.apps.server import EditorSession, create_app

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*starlette\.testclient.*httpx2", category=UserWarning)
        from fastapi.testclient import TestClient

    albedo, normals, shaded = sphere_rgbn()
    paths = {}
    for name, arr in (("albedo", albedo), ("normals", normals), ("shaded", shaded)):
        paths[name] = tmp_path / f"{name}.npy"
        np.save(paths[name], arr)
    mask = np.zeros((48, 64), np.uint8)
    cv2.circle(mask, (32, 24), 20, 255, -1)
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    session = EditorSession(sketch_path=tmp_path / "out" / "sketch.json")
    try:
        with TestClient(create_app(session, TOKEN), base_url="http://127.0.0.1") as client:
            session.open_files(paths["shaded"], paths["albedo"], paths["normals"], tmp_path / "mask.png")
            sk = lit_sketch()
            sk["light"]["midtone"][1] = [[1, 22], [17, 22]]  # mostly left of the mask's circle
            for _ in range(2):  # the estimate is cached: every preview still lists it
                r = client.post("/api/preview", json={"sketch": sk}, headers=H)
                assert r.status_code == 200, r.text
                data = r.json()
                assert data["report"]["mode"] == "relit"
                assert any(w.startswith("light.midtone[1]: ") and "lie off the object" in w
                           for w in data["report"]["warnings"]), data["report"]["warnings"]
    finally:
        session.close()


@pytest.fixture
def batch_frames(tmp_path, monkeypatch):
    """Two frames of the demo scene whose sketch's highlight stroke lies on the background."""
    from rgbnwarp.apps import batch as BT
    from rgbnwarp import io as B
    from rgbnwarp import sketch as S
    from rgbnwarp._shared.recent import Recent
    from rgbnwarp.apps.demo import demo_sketch, render_scene

    shape = (64, 64)
    rgbn, _ = render_scene(shape)
    B.write_image(tmp_path / "shaded.png", rgbn.shaded, rgbn.encoding)
    B.write_image(tmp_path / "albedo.png", rgbn.albedo, rgbn.encoding)
    B.write_normals(tmp_path / "normals.png", rgbn.normals)
    B.write_mask(tmp_path / "mask.png", rgbn.mask)
    sketch = demo_sketch(shape)
    sketch.light.highlight = [np.array([[2.0, 2.0], [6.0, 2.0]])]  # on the background, off the mask
    S.save(sketch, tmp_path / "sketch.json")
    rows = ["name,albedo,normals,shaded,mask,sketch"] + [
        f"f{i},albedo.png,normals.png,shaded.png,mask.png,sketch.json" for i in range(2)]
    (tmp_path / "manifest.csv").write_text("\n".join(rows) + "\n")
    monkeypatch.setattr(BT, "_LIGHT_CACHE", Recent(8))  # nothing remembered yet
    return tmp_path


def test_batch_frames_carry_the_warning_even_from_the_cached_estimate(batch_frames):
    from rgbnwarp.apps import batch as BT

    frames = BT.read_manifest(batch_frames / "manifest.csv", sketch=None)
    outcomes = [BT.process_frame(f, batch_frames / "out") for f in frames]  # the second hits the cache
    for o in outcomes:
        assert o.status == "done", o.message
        assert any(w.startswith("light.highlight[0]: lies off the object") for w in o.warnings), o.warnings


@pytest.mark.cluster
def test_the_batch_command_prints_each_frames_warning(batch_frames, capsys):
    from rgbnwarp.apps.cli import main

    assert main(["batch", str(batch_frames / "manifest.csv"), "--out", str(batch_frames / "cli"),
                 "--workers", "1", "--no-progress"]) == 0
    err = capsys.readouterr().err
    for name in ("f0", "f1"):
        assert f"rgbnwarp: warning: {name}: light.highlight[0]: lies off the object" in err
