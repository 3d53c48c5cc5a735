"""`rgbnwarp animate`: the deformation grown from none to full, relit at every frame."""

from __future__ import annotations

import numpy as np
import pytest

from rgbnwarp.apps import animate as A
from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp.apps.cli import main
from rgbnwarp.constraints import arc_length, build_constraints, point_at
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import InputError
from rgbnwarp.warp.run import warp

SHAPE = (64, 64)


@pytest.fixture(scope="module")
def scene():
    rgbn, _ = render_scene(SHAPE)
    return rgbn, demo_sketch(SHAPE)


@pytest.fixture(scope="module")
def closed_sketch(scene):
    """A full-object deformation: a closed L that widens a circle around the ball."""
    th = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    cx, cy, r = 28.0, 32.0, 23.0
    roi = np.c_[cx + r * np.cos(th), cy + r * np.sin(th)]
    target = np.c_[cx + (r + 5) * np.cos(th), cy + r * np.sin(th)]
    return S.Sketch(steps=[S.Step(roi=roi, target=np.vstack([target, target[:1]]))],
                    light=scene[1].light)


@pytest.fixture(scope="module")
def animation(scene):
    rgbn, sketch = scene
    return A.animate(rgbn, sketch, 5)


def test_first_frame_is_the_input_and_last_is_the_warp(scene, animation):
    rgbn, sketch = scene
    assert len(animation.frames) == 5
    np.testing.assert_array_equal(animation.times, [0, 0.25, 0.5, 0.75, 1])
    assert np.array_equal(animation.frames[0], rgbn.shaded)
    assert np.array_equal(animation.frames[-1], warp(rgbn, sketch).result)
    assert animation.frames[-1].dtype == np.float32


def test_the_deformation_grows_steadily(animation):
    frames = animation.frames
    change = [float(np.abs(f - frames[0]).mean()) for f in frames]
    assert all(b > a for a, b in zip(change, change[1:]))
    steps = np.diff(change)
    assert steps.max() < 2.5 * steps.min()  # no jump: each frame moves a similar amount
    for report in animation.reports[1:]:
        assert report["mode"] == "relit" and report["folded_pixels"] == 0
    # one light for every frame, the full warp's estimate
    lights = {tuple(np.round(r["lighting"]["direction"], 12)) for r in animation.reports[1:]}
    assert len(lights) == 1


def test_grown_target_moves_from_the_moving_arc_to_l(scene):
    rgbn, sketch = scene
    full = build_constraints(sketch.steps[0], SHAPE)
    reach = np.abs(full.displacements).max()
    t0, half, t1 = A.grow_sketches(sketch, SHAPE, [0.0, 0.5, 1.0])
    assert t1 is sketch
    at0 = build_constraints(t0.steps[0], SHAPE)
    assert np.abs(at0.displacements).max() < 0.02 * reach  # L on the moving arc: no deformation
    at_half = build_constraints(half.steps[0], SHAPE)
    assert 0.4 * reach < np.abs(at_half.displacements).max() < 0.6 * reach
    # the fixed arc stays on the same side of the ROI
    assert np.hypot(*(at_half.curves.fixed_arc.mean(0) - full.curves.fixed_arc.mean(0))) < 3.0
    # skeleton targets move from their source, paired by arc length
    src, tgt = sketch.steps[0].skeletons[0].source, sketch.steps[0].skeletons[0].target
    grown = half.steps[0].skeletons[0]
    assert np.array_equal(grown.source, src)
    n = len(grown.target)
    mid = 0.5 * (point_at(src, np.linspace(0, arc_length(src)[-1], n))
                 + point_at(tgt, np.linspace(0, arc_length(tgt)[-1], n)))
    np.testing.assert_allclose(grown.target, mid, atol=1e-12)


def test_closed_target_grows_from_the_roi(scene, closed_sketch):
    rgbn, _ = scene
    full = build_constraints(closed_sketch.steps[0], SHAPE)
    assert full.curves.closed
    t0, half = A.grow_sketches(closed_sketch, SHAPE, [0.0, 0.5])
    assert S.target_is_closed(half.steps[0])
    reach = np.abs(full.displacements).max()
    assert np.abs(build_constraints(t0.steps[0], SHAPE).displacements).max() < 0.02 * reach
    half_reach = np.abs(build_constraints(half.steps[0], SHAPE).displacements).max()
    assert 0.4 * reach < half_reach < 0.6 * reach
    anim = A.animate(rgbn, closed_sketch, 3)
    assert np.array_equal(anim.frames[-1], warp(rgbn, closed_sketch).result)


def test_split_points_on_l_move_with_their_pair(scene):
    rgbn, sketch = scene
    step = sketch.steps[0]
    on_roi, on_l = step.roi[20], step.target[20]  # the middle of the moving arc and of L
    split = S.Sketch(steps=[S.Step(roi=step.roi, target=step.target, fixed=step.fixed,
                                   split_points=np.array([on_roi, on_l]))], light=sketch.light)
    pair = build_constraints(split.steps[0], SHAPE).curves.splits[0]  # (on L, on the arc)
    t0, half = A.grow_sketches(split, SHAPE, [0.0, 0.5])
    assert len(t0.steps[0].split_points) == 0  # not apart yet: nothing to split
    np.testing.assert_array_equal(half.steps[0].split_points[0], on_roi)
    np.testing.assert_allclose(half.steps[0].split_points[1], 0.5 * (pair[0] + pair[1]), atol=1e-9)
    grown = build_constraints(half.steps[0], SHAPE).curves.splits[0]
    np.testing.assert_allclose(grown[0], 0.5 * (pair[0] + pair[1]), atol=0.5)
    anim = A.animate(rgbn, split, 3)
    assert np.array_equal(anim.frames[-1], warp(rgbn, split).result)


@pytest.mark.cluster
def test_frames_through_dask_equal_the_local_ones(scene, animation):
    from distributed import Client, LocalCluster

    rgbn, sketch = scene
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                      dashboard_address=":0") as cluster, Client(cluster) as client:
        done = []
        anim = A.animate(rgbn, sketch, 5, client=client, progress=lambda d, n: done.append((d, n)))
    assert done[-1] == (5, 5) and [d for d, _ in done] == sorted(d for d, _ in done)
    for a, b in zip(anim.frames, animation.frames):
        assert np.array_equal(a, b)


def test_colour_only_animation_of_a_plain_picture(scene):
    rgbn, sketch = scene
    anim = A.animate(rgbn.shaded, sketch, 3, relight=False)
    assert np.array_equal(anim.frames[0], rgbn.shaded)
    assert np.array_equal(anim.frames[-1], warp(rgbn.shaded, sketch).result)
    assert anim.final.report["mode"] == "color"


def test_bad_frame_counts_and_sketches(scene):
    rgbn, sketch = scene
    with pytest.raises(InputError, match=r"frames=1: need at least 2 frames"):
        A.animate(rgbn, sketch, 1)
    with pytest.raises(InputError, match=r"no warping steps: there is no deformation to animate"):
        A.animate(rgbn, S.Sketch(steps=[], light=sketch.light), 4)
    with pytest.raises(InputError, match=r"every t must be in \[0, 1\], got 1.5"):
        A.grow_sketches(sketch, SHAPE, [1.5])


# -- files and the command --------------------------------------------------------------


@pytest.fixture(scope="module")
def inputs(tmp_path_factory, scene):
    rgbn, sketch = scene
    folder = tmp_path_factory.mktemp("anim_inputs")
    B.save_rgbn(rgbn, folder)
    S.save(sketch, folder / "sketch.json")
    return folder


def anim_args(folder, out, *extra):
    return ["animate", "--albedo", str(folder / "albedo.png"), "--normals", str(folder / "normals.png"),
            "--shaded", str(folder / "shaded.png"), "--mask", str(folder / "mask.png"),
            "--sketch", str(folder / "sketch.json"), "-o", str(out), *extra]


def test_cli_writes_a_gif(inputs, tmp_path, capsys):
    import imageio.v3 as iio

    out = tmp_path / "anim.gif"
    assert main(anim_args(inputs, out, "--frames", "4", "--fps", "8")) == 0
    assert f"wrote {out}: 4 frames of 64x64 at 8 fps (relit mode)" in capsys.readouterr().out
    frames = iio.imread(out, index=None)
    assert frames.shape[:3] == (4, 64, 64)
    first = A.to_display(B.load_rgbn(None, None, inputs / "shaded.png").shaded)
    # GIF keeps 256 colours per frame
    assert np.abs(frames[0][..., :3].astype(int) - first).mean() < 3
    assert not [p for p in tmp_path.iterdir() if p.name != "anim.gif"]


def test_write_mp4_pads_odd_sizes(tmp_path, animation):
    import imageio_ffmpeg

    frames = [f[:63, :61] for f in animation.frames]
    A.write_animation(tmp_path / "a.mp4", frames, fps=10)
    n, _ = imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "a.mp4"))
    assert n == len(frames)
    assert [p.name for p in tmp_path.iterdir()] == ["a.mp4"]


def _one_line_error(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rgbnwarp: error: "), err
    return err[0]


@pytest.mark.parametrize("extra, output, message", [
    ([], "anim.avi", "unsupported animation format '.avi'; use .gif or .mp4"),
    (["--frames", "1"], "anim.gif", "--frames 1: need at least 2 frames"),
    (["--fps", "0"], "anim.gif", "--fps 0.0: must be a positive number"),
    (["--workers", "0"], "anim.gif", "--workers 0: must be a positive whole number"),
])
def test_cli_errors_exit_2_on_one_line(inputs, tmp_path, capsys, extra, output, message):
    assert main(anim_args(inputs, tmp_path / output, *extra)) == 2
    assert message in _one_line_error(capsys)
    assert not list(tmp_path.iterdir())


def test_cli_albedo_without_normals(inputs, tmp_path, capsys):
    assert main(["animate", "--albedo", str(inputs / "albedo.png"), "--shaded",
                 str(inputs / "shaded.png"), "--sketch", str(inputs / "sketch.json"),
                 "-o", str(tmp_path / "a.gif")]) == 2
    assert "--albedo and --normals go together" in _one_line_error(capsys)
