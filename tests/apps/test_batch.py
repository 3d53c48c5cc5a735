"""`rgbnwarp batch`: manifests, bit-for-bit equality with `rgbnwarp warp`, resume, bad frames, lost workers.

The frames are small (64x64) renders of the demo scene with different shading
and albedo, so that every frame's outputs differ. Clusters are small and
closed client-first, then cluster.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from rgbnwarp.apps import batch as BT
from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp._shared.recent import Recent
from rgbnwarp.apps.cli import main
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import InputError

SHAPE = (64, 64)
N_FRAMES = 6


def write_frame(folder, rgbn, gain, tint):
    """One frame's input files: the demo scene with its shading scaled and its albedo tinted."""
    folder.mkdir(parents=True, exist_ok=True)
    enc = rgbn.encoding
    albedo = np.clip(rgbn.albedo * np.asarray(tint, np.float32), 0, 1)
    B.write_image(folder / "shaded.png", np.clip(rgbn.shaded * gain, 0, 1), enc)
    B.write_image(folder / "albedo.png", albedo, enc)
    B.write_normals(folder / "normals.png", rgbn.normals)
    B.write_mask(folder / "mask.png", rgbn.mask)


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory):
    """N_FRAMES frame folders f0..f5, the sketch, and a CSV manifest (relative paths, names)."""
    root = tmp_path_factory.mktemp("frames")
    rgbn, _ = render_scene(SHAPE)
    S.save(demo_sketch(SHAPE), root / "sketch.json")
    rows = ["name,albedo,normals,shaded,mask,sketch"]
    for i in range(N_FRAMES):
        write_frame(root / f"f{i}", rgbn, 0.75 + 0.05 * i, (1.0, 1.0 - 0.04 * i, 1.0))
        rows.append(f"frame{i},f{i}/albedo.png,f{i}/normals.png,f{i}/shaded.png,f{i}/mask.png,sketch.json")
    (root / "manifest.csv").write_text("\n".join(rows) + "\n")
    return root


def warp_args(root, i, out):
    f = root / f"f{i}"
    return ["warp", "--albedo", str(f / "albedo.png"), "--normals", str(f / "normals.png"),
            "--shaded", str(f / "shaded.png"), "--mask", str(f / "mask.png"),
            "--sketch", str(root / "sketch.json"), "--out", str(out)]


@pytest.fixture(scope="module")
def reference(frames_dir, tmp_path_factory):
    """What `rgbnwarp warp` writes for each frame, run one frame at a time."""
    ref = tmp_path_factory.mktemp("reference")
    for i in range(N_FRAMES):
        assert main(warp_args(frames_dir, i, ref / f"frame{i}")) == 0
    return ref


def _without_timings(report):
    report = dict(report)
    report.pop("seconds", None)
    report.pop("seconds_total", None)
    return report


def assert_same_frame(got: Path, want: Path):
    """Every file bit for bit; report.json equal except the stage timings."""
    names = sorted(p.name for p in want.iterdir())
    assert sorted(p.name for p in got.iterdir()) == names
    for name in names:
        if name == "report.json":
            a = json.loads((got / name).read_text())
            b = json.loads((want / name).read_text())
            assert _without_timings(a) == _without_timings(b)
        else:
            assert (got / name).read_bytes() == (want / name).read_bytes(), name


@pytest.fixture(scope="module")
def cluster():
    """A small process cluster shared by the tests that submit with --scheduler."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c:
        yield c


# -- manifests --------------------------------------------------------------------------


def test_csv_manifest_resolves_paths_against_its_folder(frames_dir):
    frames = BT.read_manifest(frames_dir / "manifest.csv")
    assert [f.name for f in frames] == [f"frame{i}" for i in range(N_FRAMES)]
    assert frames[2].shaded == str((frames_dir / "f2" / "shaded.png").resolve())
    assert frames[2].sketch == str((frames_dir / "sketch.json").resolve())
    assert frames[2].where == "row 4" and frames[2].index == 2


def test_json_manifest_with_one_sketch_for_all_and_default_names(frames_dir, tmp_path):
    sub = tmp_path / "m"
    sub.mkdir()
    rel = os.path.relpath(frames_dir, sub)
    data = {"sketch": f"{rel}/sketch.json",
            "frames": [{"albedo": f"{rel}/f{i}/albedo.png", "normals": f"{rel}/f{i}/normals.png",
                        "shaded": f"{rel}/f{i}/shade d{i}.png"} for i in range(2)]}
    (sub / "m.json").write_text(json.dumps(data))
    frames = BT.read_manifest(sub / "m.json")
    assert [f.name for f in frames] == ["shade_d0", "shade_d1"]
    assert all(f.sketch == str((frames_dir / "sketch.json").resolve()) for f in frames)
    assert frames[0].mask is None and frames[1].where == "frames[1]"


def test_csv_manifest_without_sketch_column_takes_the_sketch_option(frames_dir, tmp_path):
    (tmp_path / "m.csv").write_text("albedo,normals,shaded\na.png,n.png,s.png\n")
    with pytest.raises(InputError, match=r"row 2: missing sketch \(or give one sketch for all"):
        BT.read_manifest(tmp_path / "m.csv")
    frames = BT.read_manifest(tmp_path / "m.csv", sketch=frames_dir / "sketch.json")
    assert frames[0].sketch == str((frames_dir / "sketch.json").resolve())


@pytest.mark.parametrize("text, suffix, message", [
    ("albedo,normals,shaded,sketch,colour\na,b,c,d,e\n", ".csv", r"row 2: unknown column\(s\) colour"),
    ("albedo,normals,shaded,sketch\na,b,,d\n", ".csv", r"row 2: missing shaded"),
    ("albedo,normals,shaded,sketch,name\na,b,c,d,x\na,b,c,d,x\n", ".csv", r"row 3: name 'x' repeats row 2"),
    ("albedo,normals,shaded,sketch,name\na,b,c,d,../up\n", ".csv", r"name '../up' must start with"),
    ("albedo,normals,shaded,sketch\na,b,c,d,e\n", ".csv", r"row 2 has more cells than the header"),
    ("# only a comment\n", ".csv", r"is empty; write a header row"),
    ("albedo,normals,shaded,sketch\n", ".csv", r"lists no frames"),
    ("[{\"albedo\": 1}]", ".json", r"frames\[0\]: every value must be a text"),
    ("{\"frames\": 3}", ".json", r"needs a 'frames' list"),
    ("[1, 2", ".json", r"not valid JSON"),
    ("x", ".txt", r"expected a .csv or .json file"),
])
def test_bad_manifests_name_the_row_and_the_fix(tmp_path, text, suffix, message):
    path = tmp_path / f"m{suffix}"
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        BT.read_manifest(path)


def test_missing_manifest(tmp_path):
    with pytest.raises(InputError, match=r"manifest .*nope.csv: no such file"):
        BT.read_manifest(tmp_path / "nope.csv")


# -- runs ---------------------------------------------------------------------------------


@pytest.mark.cluster
def test_batch_equals_single_frame_warp_bit_for_bit(frames_dir, reference, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["batch", str(frames_dir / "manifest.csv"), "--out", str(out), "--workers", "2",
                 "--no-progress"])
    printed = capsys.readouterr().out
    assert code == 0
    assert f"{N_FRAMES} done, 0 skipped, 0 failed of {N_FRAMES} frames" in printed
    assert "(2 worker(s))" in printed
    for i in range(N_FRAMES):
        assert_same_frame(out / f"frame{i}", reference / f"frame{i}")
    assert sorted(p.name for p in out.iterdir()) == [f"frame{i}" for i in range(N_FRAMES)]


def _running(dask_worker):
    """Tasks a worker is running, cancelled ones included (they finish on their own)."""
    return len(dask_worker.state.executing)


def _wait_idle(address):
    """Wait until no worker runs a task any more, so that no late frame lands after this."""
    from distributed import Client

    with Client(address) as client:
        while any(client.run(_running).values()):
            time.sleep(0.05)


@pytest.mark.cluster
def test_resume_after_an_interruption(frames_dir, reference, cluster, tmp_path):
    out = tmp_path / "out"
    seen = []

    def interrupt(outcome):
        seen.append(outcome)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        BT.run_batch(frames_dir / "manifest.csv", out, scheduler=cluster.scheduler_address,
                     progress=False, on_frame=interrupt)
    _wait_idle(cluster.scheduler_address)
    assert len(seen) == 1 and seen[0].status == "done"
    complete = {p.name for p in out.iterdir() if not p.name.startswith(".")}
    assert seen[0].name in complete and len(complete) < N_FRAMES
    for name in complete:  # whatever exists is whole
        assert_same_frame(out / name, reference / name)
    # what a harder interruption leaves: a staging folder, and a frame folder without its report
    missing = sorted({f"frame{i}" for i in range(N_FRAMES)} - complete)
    (out / f".{missing[0]}.x1y2.part").mkdir()
    (out / f".{missing[0]}.x1y2.part" / "result.png").write_bytes(b"half")
    if len(missing) > 1:
        (out / missing[1]).mkdir()
        (out / missing[1] / "result.png").write_bytes(b"copied by hand")

    statuses = {}
    report = BT.run_batch(frames_dir / "manifest.csv", out, scheduler=cluster.scheduler_address,
                          resume=True, progress=False,
                          on_frame=lambda o: statuses.__setitem__(o.name, o.status))
    assert {n for n, s in statuses.items() if s == "skipped"} == complete
    assert {n for n, s in statuses.items() if s == "done"} == set(missing)
    assert report.count("failed") == 0
    for i in range(N_FRAMES):
        assert_same_frame(out / f"frame{i}", reference / f"frame{i}")
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_corrupt_frame_in_the_middle_is_reported_and_the_others_finish(frames_dir, reference, cluster,
                                                                       tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "shaded.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 20)
    rows = ["name,albedo,normals,shaded,mask,sketch"]
    for i in range(N_FRAMES):
        f = frames_dir / f"f{i}"
        shaded = bad / "shaded.png" if i == 2 else f / "shaded.png"
        rows.append(f"frame{i},{f / 'albedo.png'},{f / 'normals.png'},{shaded},{f / 'mask.png'},"
                    f"{frames_dir / 'sketch.json'}")
    manifest = tmp_path / "corrupt.csv"
    manifest.write_text("\n".join(rows) + "\n")
    out = tmp_path / "out"
    code = main(["batch", str(manifest), "--out", str(out), "--scheduler", cluster.scheduler_address,
                 "--no-progress"])
    captured = capsys.readouterr()
    assert code == 2
    error = [ln for ln in captured.err.splitlines() if ln.startswith("rgbnwarp: error:")]
    assert len(error) == 1 and "Traceback" not in captured.err
    assert "1 of 6 frame(s) failed: frame2 (row 4):" in error[0]
    assert str(bad / "shaded.png") in error[0]
    assert "rerun with --resume" in error[0]
    assert "frame2  failed" in captured.out
    assert not (out / "frame2").exists()
    for i in (0, 1, 3, 4, 5):
        assert_same_frame(out / f"frame{i}", reference / f"frame{i}")


def test_when_every_frame_fails_no_empty_folder_is_left(frames_dir, cluster, tmp_path, capsys):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 20)
    f = frames_dir / "f0"
    manifest = tmp_path / "allbad.csv"
    manifest.write_text("name,albedo,normals,shaded,sketch\n"
                        f"a,{f / 'albedo.png'},{f / 'normals.png'},{bad},{frames_dir / 'sketch.json'}\n"
                        f"b,{f / 'albedo.png'},{f / 'normals.png'},{bad},{frames_dir / 'sketch.json'}\n")
    out = tmp_path / "never"
    code = main(["batch", str(manifest), "--out", str(out), "--scheduler", cluster.scheduler_address,
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert "2 of 2 frame(s) failed" in err and "No frame was written" in err
    assert not out.exists()


@pytest.mark.cluster
def test_a_worker_killed_mid_run_does_not_stop_the_job(frames_dir, reference, tmp_path):
    from distributed import Client, LocalCluster

    killed = {}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster, Client(cluster) as client:

        pids = client.run(os.getpid)

        def kill_one(outcome):
            if killed or outcome.status != "done":
                return
            # the worker that just finished a frame is given the next one: kill it while it runs
            # (or, if the scheduler gave that one to the other worker, the other one)
            for _ in range(2000):
                processing = client.processing()
                busy = [w for w in (outcome.worker, *processing) if processing.get(w)]
                if busy:
                    os.kill(pids[busy[0]], signal.SIGKILL)
                    killed.update(worker=busy[0], keys=list(processing[busy[0]]))
                    return
                time.sleep(0.005)

        report = BT.run_batch(frames_dir / "manifest.csv", tmp_path / "out", client=client,
                              progress=False, on_frame=kill_one)
    assert killed, "no worker was busy after the first frame"
    assert report.count("done") == N_FRAMES
    lost = {int(str(k).split("-")[2]) for k in killed["keys"]}
    for index in lost:  # what the killed worker was running was run again elsewhere
        assert report.frames[index].worker != killed["worker"]
    for i in range(N_FRAMES):
        assert_same_frame(tmp_path / "out" / f"frame{i}", reference / f"frame{i}")


# -- command-line errors ----------------------------------------------------------------


def _one_line_error(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rgbnwarp: error: "), err
    return err[0]


def test_cli_missing_manifest(tmp_path, capsys):
    assert main(["batch", str(tmp_path / "none.csv"), "--out", str(tmp_path / "o")]) == 2
    assert "none.csv: no such file" in _one_line_error(capsys)
    assert not (tmp_path / "o").exists()


def test_cli_bad_worker_count_and_scheduler_address(frames_dir, tmp_path, capsys):
    manifest = str(frames_dir / "manifest.csv")
    assert main(["batch", manifest, "--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert "--workers 0: must be a positive whole number" in _one_line_error(capsys)
    assert main(["batch", manifest, "--out", str(tmp_path / "o"), "--scheduler", "localhost"]) == 2
    assert "expected an address like tcp://HOST:PORT" in _one_line_error(capsys)


def test_cli_unreachable_scheduler(frames_dir, tmp_path, capsys, monkeypatch):
    import socket

    monkeypatch.setattr(BT, "CONNECT_TIMEOUT", "1s")
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["batch", str(frames_dir / "manifest.csv"), "--out", str(tmp_path / "o"),
                 "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    assert "cannot connect" in _one_line_error(capsys)


def test_cli_out_is_a_file(frames_dir, tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert main(["batch", str(frames_dir / "manifest.csv"), "--out", str(tmp_path / "f")]) == 2
    assert "exists and is not a folder" in _one_line_error(capsys)


def test_cli_bad_lighting_file_fails_before_any_frame(frames_dir, tmp_path, capsys):
    (tmp_path / "light.json").write_text("{}")
    assert main(["batch", str(frames_dir / "manifest.csv"), "--out", str(tmp_path / "o"),
                 "--lighting", str(tmp_path / "light.json")]) == 2
    assert "light.json" in _one_line_error(capsys)
    assert not (tmp_path / "o").exists()


def test_process_frame_relights_with_a_lighting_file(frames_dir, tmp_path):
    """A frame whose sketch has no light strokes fails without --lighting and works with it."""
    _, lighting = render_scene(SHAPE)
    lighting.save(tmp_path / "light.json")
    S.save(S.Sketch(steps=demo_sketch(SHAPE).steps), tmp_path / "nolight.json")
    frame = BT.read_manifest(frames_dir / "manifest.csv", sketch=None)[1]
    frame = BT.Frame(**{**frame.__dict__, "sketch": str(tmp_path / "nolight.json")})
    failed = BT.process_frame(frame, tmp_path / "a")
    assert failed.status == "failed" and "relighting needs the light" in failed.message
    assert not (tmp_path / "a" / frame.name).exists()
    done = BT.process_frame(frame, tmp_path / "b", BT.FrameOptions(lighting=str(tmp_path / "light.json")))
    assert done.status == "done" and done.details["mode"] == "relit", done.message
    report = json.loads((tmp_path / "b" / frame.name / "report.json").read_text())
    assert report["lighting"]["shininess"] == pytest.approx(lighting.shininess)


def test_csv_rows_are_named_by_their_line_in_the_file(tmp_path):
    (tmp_path / "m.csv").write_text("# frames of the walk cycle\nalbedo,normals,shaded,sketch\n\n"
                                    "a,b,c,d\n# a note\na,b,,d\n")
    with pytest.raises(InputError, match=r"row 6: missing shaded"):
        BT.read_manifest(tmp_path / "m.csv")


def test_frames_of_one_picture_and_strokes_estimate_the_light_once(frames_dir, tmp_path, monkeypatch):
    """The estimate is cached per picture (files, sizes, times) and strokes; same light, same pictures."""
    from rgbnwarp import light

    calls = []
    real = light.estimate_lighting

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr("rgbnwarp.warp.run.estimate_lighting", counting)  # (where the warp binds it)
    monkeypatch.setattr(BT, "_LIGHT_CACHE", Recent(8))  # nothing remembered yet
    frame = BT.read_manifest(frames_dir / "manifest.csv", sketch=None)[0]
    first = BT.process_frame(frame, tmp_path / "a")
    second = BT.process_frame(BT.Frame(**{**frame.__dict__, "name": "again"}), tmp_path / "a")
    assert first.status == second.status == "done", (first.message, second.message)
    assert len(calls) == 1
    a = json.loads((tmp_path / "a" / frame.name / "report.json").read_text())
    b = json.loads((tmp_path / "a" / "again" / "report.json").read_text())
    assert a["lighting"] == b["lighting"]
    assert (tmp_path / "a" / frame.name / "result.png").read_bytes() == \
        (tmp_path / "a" / "again" / "result.png").read_bytes()
    # another picture (a touched file counts as another) estimates again
    os.utime(frame.shaded, ns=(1, 1))
    BT.process_frame(BT.Frame(**{**frame.__dict__, "name": "touched"}), tmp_path / "a")
    assert len(calls) == 2
