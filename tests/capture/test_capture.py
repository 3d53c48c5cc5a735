"""rgbnwarp.capture: photometric stereo on rendered captures, the inputs it reads, mirror spheres."""

from __future__ import annotations

import json

import numpy as np
import pytest

import capture_scenes as S
from rgbnwarp import io as B
from rgbnwarp.capture import (RobustOptions, SphereCircle, capture_files, circle_from_mask,
                              integrability, photometric_stereo, read_light_rows, resolve_inputs,
                              sphere_light)
from rgbnwarp.errors import InputError


@pytest.fixture(scope="module")
def scene():
    z, n, albedo = S.bumps()
    return z, n, albedo, S.lights_ring(24)


def test_lambertian_render_gives_the_normals_and_albedo(scene):
    z, n, albedo, lights = scene
    photos = S.render(n, albedo, lights, noise=0.001)
    rgbn, report = photometric_stereo(list(photos), lights)
    err = S.angles(rgbn.normals, n, rgbn.mask)
    assert rgbn.mask.all()
    assert err.mean() <= 0.5, err.mean()
    # albedo per channel, in the photos' units (gain 0.8 of the render)
    rel = np.abs(rgbn.albedo - 0.8 * albedo) / (0.8 * albedo)
    assert np.median(rel) < 0.01 and rel.max() < 0.1
    assert report["photos"] == 24 and report["solved_pixels"] == n.shape[0] * n.shape[1]
    assert report["observations"]["saturated"] == 0
    # a real surface's normals integrate: curl far below the gradients' size
    assert report["integrability"]["mean_abs_curl"] < 0.01 * report["integrability"]["gradient_rms"]
    # the shaded picture is the most frontal photo, as it was given
    k = int(np.argmax(lights[:, 2]))
    assert report["shaded_photo"]["index"] == k
    np.testing.assert_array_equal(rgbn.shaded, photos[k])


def test_noise_free_lambertian_is_exact_for_both_methods(scene):
    z, n, albedo, lights = scene
    photos = S.render(n, albedo, lights)
    for method in ("robust", "ls"):
        rgbn, _ = photometric_stereo(photos, lights, method=method)
        lit = (np.einsum("hwc,kc->khw", n, lights) > 0).all(axis=0)
        err = S.angles(rgbn.normals, n, lit if method == "ls" else rgbn.mask)
        assert err.max() < 0.05, (method, err.max())


@pytest.mark.slow
def test_shadows_and_highlights_robust_three_times_better_than_ls(scene):
    z, n, albedo, lights = scene
    photos = S.render(n, albedo, lights, z=z, specular=0.5, shininess=80, noise=0.002)
    assert (photos >= 1).any()  # some highlights saturate
    assert (S.render(n, albedo, lights, z=z) == 0).mean() > 0.02  # and cast shadows fall
    robust, rep = photometric_stereo(photos, lights)
    ls, _ = photometric_stereo(photos, lights, method="ls")
    e_r = S.angles(robust.normals, n, robust.mask).mean()
    e_ls = S.angles(ls.normals, n, ls.mask).mean()
    assert e_r * 3 <= e_ls, (e_r, e_ls)
    assert e_r < 1.0
    obs = rep["observations"]
    assert obs["saturated"] > 0 and obs["shadowed"] > 0 and obs["bright_outliers"] > 0
    assert obs["inliers"] + obs["shadowed"] + obs["saturated"] + obs["bright_outliers"] == obs["total"]
    assert 0 < obs["outlier_fraction"] < 1


def test_intensities_are_divided_out(scene):
    z, n, albedo, lights = scene
    inten = np.linspace(0.5, 1.5, len(lights))[:, None] * np.array([1.0, 0.8, 1.2])
    photos = S.render(n, albedo, lights) * inten[:, None, None, :].astype(np.float32)
    rgbn, _ = photometric_stereo(photos, lights, intensities=inten)
    assert S.angles(rgbn.normals, n, rgbn.mask).mean() < 0.05
    np.testing.assert_allclose(rgbn.albedo, 0.8 * albedo, rtol=2e-3)
    # grey intensities (K,) are taken as the same in every channel
    grey = np.linspace(0.5, 1.5, len(lights))
    photos = S.render(n, albedo, lights) * grey[:, None, None, None].astype(np.float32)
    rgbn, _ = photometric_stereo(photos, lights, intensities=grey)
    np.testing.assert_allclose(rgbn.albedo, 0.8 * albedo, rtol=2e-3)


def test_integer_arrays_are_codes_like_files(scene, tmp_path):
    z, n, albedo, lights = scene
    photos = S.render(n, albedo, lights)
    codes = np.rint(photos * 65535).astype(np.uint16)
    a, _ = photometric_stereo(list(codes), lights, colorspace="linear")
    names = S.write_diligent(tmp_path / "dl", photos, lights)
    b, _ = photometric_stereo([str(tmp_path / "dl" / nm) for nm in names], lights,
                              colorspace="linear")
    # a code may differ by one where rounding meets .5, and move a rank-band edge
    assert S.angles(a.normals, b.normals, a.mask).max() < 0.1
    assert S.angles(a.normals, n, a.mask).mean() < 0.05
    with pytest.raises(InputError, match=r"images\[0\]: expected .* uint8/uint16 codes"):
        photometric_stereo([c.astype(np.int32) for c in codes], lights)


def test_disk_backed_stack_gives_the_same_result(scene):
    z, n, albedo, lights = scene
    photos = S.render(n, albedo, lights, z=z, specular=0.5, noise=0.002)
    a, ra = photometric_stereo(photos, lights)
    b, rb = photometric_stereo(photos, lights, memory_limit=1000)
    assert rb["stack_on_disk"] and not ra["stack_on_disk"]
    np.testing.assert_array_equal(a.normals, b.normals)
    np.testing.assert_array_equal(a.albedo, b.albedo)


def test_options_and_api_errors(scene):
    z, n, albedo, lights = scene
    photos = list(S.render(n, albedo, lights[:6]))
    with pytest.raises(InputError, match="lights has 5 rows but there are 6 photos"):
        photometric_stereo(photos, lights[:5])
    with pytest.raises(InputError, match="at least 3"):
        photometric_stereo(photos[:2], lights[:2])
    flat = lights[:6].copy()
    flat[:, 2] = 0.0  # all in the image plane
    with pytest.raises(InputError, match="coplanar"):
        photometric_stereo(photos, flat)
    nan = lights[:6].copy()
    nan[3, 1] = np.nan
    with pytest.raises(InputError, match=r"lights\[3\].*not finite"):
        photometric_stereo(photos, nan)
    black = [p.copy() for p in photos]
    black[2][:] = 0
    with pytest.raises(InputError, match=r"images\[2\]: is all black"):
        photometric_stereo(black, lights[:6])
    small = photos[:5] + [photos[5][:-1]]
    with pytest.raises(InputError, match=r"images\[5\]: is 88x71 but images\[0\] is 88x72"):
        photometric_stereo(small, lights[:6])
    with pytest.raises(InputError, match="mask is 3x3"):
        photometric_stereo(photos, lights[:6], mask=np.ones((3, 3), bool))
    with pytest.raises(InputError, match="dark \\+ bright"):
        RobustOptions(dark=0.5, bright=0.5)
    with pytest.raises(InputError, match="method must be"):
        photometric_stereo(photos, lights[:6], method="median")
    with pytest.raises(InputError, match="exactly one"):
        photometric_stereo(photos, None)


def test_mask_limits_the_estimate(scene):
    z, n, albedo, lights = scene
    photos = S.render(n, albedo, lights)
    mask = np.zeros(n.shape[:2], bool)
    mask[10:40, 20:60] = True
    rgbn, rep = photometric_stereo(photos, lights, mask=mask)
    np.testing.assert_array_equal(rgbn.mask, mask)
    assert (rgbn.normals[~mask] == 0).all() and (rgbn.albedo[~mask] == 0).all()
    assert rep["mask_pixels"] == mask.sum()


def test_integrability_of_a_surface_and_of_noise(rng):
    z, n, _ = S.bumps()
    mask = np.ones(z.shape, bool)
    good = integrability(n, mask)
    noisy = n + rng.normal(0, 0.2, n.shape)
    noisy /= np.linalg.norm(noisy, axis=-1, keepdims=True)
    bad = integrability(noisy, mask)
    assert good["mean_abs_curl"] < 1e-3 < 0.05 < bad["mean_abs_curl"]
    assert good["cells"] == (z.shape[0] - 1) * (z.shape[1] - 1)
    # rotating the picture by 90 degrees (with its normals) keeps a surface a surface
    rot = np.rot90(n).copy()
    rot[..., 0], rot[..., 1] = -np.rot90(n)[..., 1], np.rot90(n)[..., 0]
    assert integrability(rot, np.ones(rot.shape[:2], bool))["mean_abs_curl"] < 1e-3


# -- inputs ------------------------------------------------------------------------------


def test_diligent_folder_manifests_and_photo_lists_agree(scene, tmp_path):
    z, n, albedo, lights = scene
    inten = np.tile([[1.0, 0.9, 1.1]], (len(lights), 1))
    photos = S.render(n, albedo, lights) * inten[:, None, None, :].astype(np.float32) / 1.1
    mask = np.ones(n.shape[:2], bool)
    mask[:4] = False
    names = S.write_diligent(tmp_path / "dl", photos, lights, inten, mask)
    ci = resolve_inputs([tmp_path / "dl"])
    assert [p.name for p in ci.photos] == names and ci.colorspace == "linear"
    np.testing.assert_allclose(ci.directions, lights, atol=1e-7)
    assert ci.mask.name == "mask.png" and ci.rows[4] == "light_directions.txt row 5"
    # the same capture as a JSON manifest, a CSV manifest, and photos + light file
    entries = [{"file": f"dl/{nm}", "direction": list(l), "intensity": list(i)}
               for nm, l, i in zip(names, lights, inten)]
    (tmp_path / "m.json").write_text(json.dumps({"photos": entries, "mask": "dl/mask.png",
                                                 "colorspace": "linear"}))
    rows = ["file,x,y,z,r,g,b"] + [f"dl/{nm},{l[0]},{l[1]},{l[2]},{i[0]},{i[1]},{i[2]}"
                                   for nm, l, i in zip(names, lights, inten)]
    (tmp_path / "m.csv").write_text("\n".join(rows) + "\n")
    results = {}
    for key, args in {
        "folder": dict(inputs=[tmp_path / "dl"]),
        "json": dict(inputs=[tmp_path / "m.json"]),
        "csv": dict(inputs=[tmp_path / "m.csv"], mask=tmp_path / "dl" / "mask.png",
                    colorspace="linear"),
        "photos": dict(inputs=[tmp_path / "dl" / nm for nm in names],
                       lights=tmp_path / "dl" / "light_directions.txt",
                       intensities=tmp_path / "dl" / "light_intensities.txt",
                       mask=tmp_path / "dl" / "mask.png", colorspace="linear"),
    }.items():
        inputs = args.pop("inputs")
        cap, written = capture_files(inputs, tmp_path / f"out_{key}", **args)
        results[key] = cap
        assert sorted(p.name for p in written.values()) == sorted(
            ["albedo.png", "normals.png", "shaded.png", "mask.png", "lights.json", "report.json",
             "preview.png"])
    ref = results["folder"].rgbn
    assert S.angles(ref.normals, n, ref.mask).mean() < 0.05
    np.testing.assert_array_equal(ref.mask, mask)
    for key, cap in results.items():
        np.testing.assert_allclose(cap.rgbn.normals, ref.normals, atol=1e-6, err_msg=key)
        np.testing.assert_allclose(cap.rgbn.albedo, ref.albedo, atol=1e-6, err_msg=key)
    # the lights.json written can be given back as the light file
    dirs, labels = read_light_rows(tmp_path / "out_folder" / "lights.json")
    np.testing.assert_allclose(dirs, lights, atol=1e-7)
    assert labels[0] == "lights.json row 1"


def test_written_files_read_back_as_the_capture(scene, tmp_path):
    z, n, albedo, lights = scene
    photos = S.render(n, albedo, lights, noise=0.001)
    S.write_diligent(tmp_path / "dl", photos, lights)
    cap, written = capture_files([tmp_path / "dl"], tmp_path / "out", float_arrays=True)
    rgbn = B.load_rgbn(written["albedo.png"], written["normals.png"], written["shaded.png"],
                       written["mask.png"])
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    scale = report["albedo_scale"]
    assert scale > 1  # auto: the 99.9th percentile of the albedo's top channel maps to 1
    np.testing.assert_allclose(rgbn.albedo, np.clip(cap.rgbn.albedo * scale, 0, 1), atol=2e-4)
    assert S.angles(rgbn.normals, cap.rgbn.normals, rgbn.mask).max() < 0.05  # 16-bit map
    np.testing.assert_allclose(rgbn.shaded, cap.rgbn.shaded, atol=1e-4)
    np.testing.assert_array_equal(np.load(written["normals.npy"]), cap.rgbn.normals)
    lights_json = json.loads((tmp_path / "out" / "lights.json").read_text())
    assert lights_json["albedo_scale"] == scale
    np.testing.assert_allclose(lights_json["lights"][0]["intensity"], [1 / scale] * 3)
    assert set(report["files"]) >= {"albedo.png", "report.json", "lights.json", "normals.npy"}
    # shading with the file's albedo and lights reproduces a photo (what warp relies on)
    k = 5
    l = np.array(lights_json["lights"][k]["direction"])
    i = np.array(lights_json["lights"][k]["intensity"])
    model = rgbn.albedo * i * np.clip(rgbn.normals @ l, 0, None)[..., None]
    assert np.abs(model - photos[k])[rgbn.mask].mean() < 0.003


def test_missing_diligent_photos_are_skipped_with_a_warning(scene, tmp_path):
    z, n, albedo, lights = scene
    S.write_diligent(tmp_path / "dl", S.render(n, albedo, lights), lights)
    (tmp_path / "dl" / "003.png").unlink()
    with pytest.warns(UserWarning, match="1 of the 24 photos in filenames.txt are missing"):
        ci = resolve_inputs([tmp_path / "dl"])
    assert len(ci.photos) == 23 and ci.rows[2] == "light_directions.txt row 4"


@pytest.mark.parametrize("text, match", [
    ("0 0 1\n0 1\n1 0 1\n", r"L.txt row 2: has 2 numbers; expected 3"),
    ("0 0 1\n0 nan 1\n1 0 1\n", r"L.txt row 2: \(0, nan, 1\) is not finite"),
    ("0 0 1\n0 0 0\n1 0 1\n", r"L.txt row 2: direction \(0, 0, 0\) has zero length"),
    ("0 0 1\n0 x 1\n1 0 1\n", r"L.txt row 2: '0 x 1' is not a light direction"),
    ("# only a comment\n", r"L.txt: holds no rows"),
])
def test_bad_light_files_name_the_row(tmp_path, text, match):
    (tmp_path / "L.txt").write_text(text)
    with pytest.raises(InputError, match=match):
        read_light_rows(tmp_path / "L.txt")


def test_light_file_formats(tmp_path):
    (tmp_path / "a.txt").write_text("# x y z\n0, 0, 2\n\n3 0 4  # comment\n")
    dirs, labels = read_light_rows(tmp_path / "a.txt")
    np.testing.assert_allclose(dirs, [[0, 0, 1], [0.6, 0, 0.8]])
    assert labels == ["a.txt row 2", "a.txt row 4"]
    (tmp_path / "b.json").write_text("[[0, 0, 1], [0, 0.6, 0.8]]")
    np.testing.assert_allclose(read_light_rows(tmp_path / "b.json")[0], [[0, 0, 1], [0, 0.6, 0.8]])
    (tmp_path / "i.txt").write_text("2\n1 2 3\n")
    np.testing.assert_allclose(read_light_rows(tmp_path / "i.txt", kind="intensities")[0],
                               [[2, 2, 2], [1, 2, 3]])
    (tmp_path / "j.txt").write_text("1 0 3\n")
    with pytest.raises(InputError, match=r"j.txt row 1: intensity \(1, 0, 3\) must be positive"):
        read_light_rows(tmp_path / "j.txt", kind="intensities")


# -- mirror sphere ---------------------------------------------------------------------


def test_mirror_sphere_lights_within_a_degree():
    shape = (160, 200)
    circle = (64.3, 70.6, 41.2)
    lights = S.lights_ring(24, elevations=(30.0, 50.0, 70.0, 88.0))
    sphere = SphereCircle(*circle)
    worst = 0.0
    for l in lights:
        img = S.mirror_sphere(shape, circle, l)
        d, info = sphere_light(np.repeat(img[..., None], 3, axis=2), sphere,
                               saturated=img >= 1.0)
        worst = max(worst, np.degrees(np.arccos(np.clip(d @ l, -1, 1))))
        assert info["pixels"] > 3
    assert worst <= 1.0, worst


def test_circle_from_a_sphere_mask_and_errors():
    h, w = 120, 150
    y, x = np.mgrid[0:h, 0:w]
    disk = (x - 71.3) ** 2 + (y - 52.8) ** 2 <= 30.5 ** 2
    disk[5:8, 5:8] = True  # a speck elsewhere is ignored
    c = circle_from_mask(disk)
    assert abs(c.cx - 71.3) < 0.1 and abs(c.cy - 52.8) < 0.1 and abs(c.r - 30.5) < 0.3
    with pytest.raises(InputError, match="is empty"):
        circle_from_mask(np.zeros((10, 10), bool))
    with pytest.raises(InputError, match="no highlight on the mirror sphere"):
        sphere_light(np.zeros((h, w, 3)), c, label="p.png")
    with pytest.raises(InputError, match="expected CX,CY,R"):
        SphereCircle.parse("1,2")


def test_capture_with_lights_calibrated_from_a_mirror_sphere(scene):
    z, n, albedo, lights = scene
    h, w = n.shape[:2]
    # the object on the left, a chrome ball on the right of a wider frame
    big_n = np.zeros((h, w + 70, 3))
    big_n[..., 2] = 1.0
    big_n[:, :w] = n
    big_a = np.zeros((h, w + 70, 3))
    big_a[:, :w] = albedo
    circle = (w + 35.0, h / 2, 30.0)
    photos = S.render(big_n, big_a, lights)
    for k, l in enumerate(lights):
        ball = S.mirror_sphere((h, w + 70), circle, l)
        photos[k][:, w:] = ball[:, w:, None]
    mask = np.zeros((h, w + 70), bool)
    mask[:, :w] = True
    rgbn, rep = photometric_stereo(photos, None, mask=mask, sphere=SphereCircle(*circle))
    assert rep["lights"]["source"] == "mirror sphere"
    assert len(rep["sphere"]["highlights"]) == len(lights)
    assert S.angles(rgbn.normals[:, :w], n, rgbn.mask[:, :w]).mean() < 0.5
    # without a mask the ball's disk is left out of the estimate
    rgbn2, _ = photometric_stereo(photos, None, sphere=SphereCircle(*circle))
    assert not rgbn2.mask[int(circle[1]), int(circle[0])]


# -- real data ------------------------------------------------------------------------------


def test_diligent_ball_robust_beats_least_squares(data_dir):
    folder = data_dir / "ball"
    gt = np.load(folder / "normal_gt.npy")
    ci = resolve_inputs([folder])
    mask = B.read_mask(ci.mask)
    errs = {}
    for method in ("ls", "robust"):
        rgbn, rep = photometric_stereo([str(p) for p in ci.photos], ci.directions, ci.intensities,
                                       mask, colorspace="linear", method=method)
        errs[method] = S.angles(rgbn.normals, gt, rgbn.mask).mean()
    assert abs(errs["ls"] - 4.61) < 0.02  # the data README's least-squares figure
    assert errs["robust"] <= 2.5 and errs["robust"] <= 0.75 * errs["ls"], errs
