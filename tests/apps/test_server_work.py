"""The editor's server keeps the work true and safe: Save and the autosave never replace a file that
is not a sketch, another tab's change is a conflict (never silently the last writer's), Apply is
a job with progress that can be cancelled, preview messages are in full-picture pixels and page
words, and `rgbnwarp edit FOLDER` opens the demo's folder and says what it writes.

In-process (FastAPI's TestClient); the page's side is in tests/test_editor_browser_*.py.
"""

from __future__ import annotations

import json
import os
import threading
import time
import warnings

import numpy as np
import pytest

from rgbnwarp import sketch as S
from rgbnwarp.errors import InputError
from rgbnwarp.apps.server import EditorSession, create_app
from rgbnwarp.apps.server.jobs import Cancelled, Job, stage_fraction
from rgbnwarp.apps.server.session import page_words, sketch_file_problem
from rgbnwarp.apps.server.rendering import reduce_rgbn

from test_server import H, TOKEN, a_sketch, files, lit_sketch  # noqa: F401 - fixtures are used by name

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message=r".*starlette\.testclient.*httpx2", category=UserWarning)
    from fastapi.testclient import TestClient


@pytest.fixture
def opened(tmp_path, files):
    s = EditorSession(sketch_path=tmp_path / "work" / "sketch.json")
    s.open_files(files["shaded"], files["albedo"], files["normals"])
    with TestClient(create_app(s, TOKEN), base_url="http://127.0.0.1") as c:
        yield c
    s.close()


def tab(name):
    return {**H, "X-RGBNWarp-Client": name}


# -- Save and the autosave never replace what is not a sketch ----------------------------------------


def test_what_is_a_sketch_file(tmp_path):
    (tmp_path / "notes.txt").write_text("my notes\n")
    (tmp_path / "pic.webp").write_bytes(b"RIFF\x10\x00\x00\x00WEBPVP8 " + bytes(range(40)))
    (tmp_path / "pic.bmp").write_bytes(b"BM" + bytes(60))
    (tmp_path / "other.json").write_text('{"name": "a package"}')
    (tmp_path / "empty.json").write_text("")
    (tmp_path / "broken-sketch.json").write_text('{"format": "rgbnwarp.sketch", "version": 1, "steps": [{}]}')
    (tmp_path / "folder.json").mkdir()
    assert sketch_file_problem(tmp_path / "missing.json") is None
    assert sketch_file_problem(tmp_path / "empty.json") is None
    assert sketch_file_problem(tmp_path / "broken-sketch.json") is None  # a sketch with problems is the user's sketch
    for name, why in (("notes.txt", "it is not JSON text"), ("pic.webp", "it is not JSON text"),
                      ("pic.bmp", "it is not JSON text"), ("other.json", 'JSON without "format": "rgbnwarp.sketch"')):
        text = sketch_file_problem(tmp_path / name)
        assert text.startswith(f"{tmp_path / name}: exists and is not a sketch file ({why}); the editor never "
                               "replaces it"), text
    assert "is not a regular file" in sketch_file_problem(tmp_path / "folder.json")


@pytest.mark.parametrize("name, data", [("notes.txt", b"shopping: milk\n"),
                                        ("pic.webp", b"RIFF\x10\x00\x00\x00WEBPVP8 \x00\x01"),
                                        ("pic.bmp", b"BM" + bytes(60))])
def test_save_refuses_a_file_that_is_not_a_sketch_and_leaves_it(tmp_path, files, name, data):
    (tmp_path / "mine").mkdir()
    path = tmp_path / "mine" / name
    path.write_bytes(data)
    s = EditorSession(sketch_path=path)
    try:
        s.open_files(files["shaded"], files["albedo"], files["normals"])
        with TestClient(create_app(s, TOKEN), base_url="http://127.0.0.1") as c:
            r = c.post("/api/sketch/save", json={"sketch": a_sketch()}, headers=H)
            assert r.status_code == 422
            assert r.json()["error"].startswith(f"Save: {path}: exists and is not a sketch file")
            # a download needs no file: the text comes back, nothing is written
            r = c.post("/api/sketch/save", json={"sketch": a_sketch(), "download": True}, headers=H)
            assert r.status_code == 200 and r.json()["path"] is None and r.json()["text"].startswith("{")
    finally:
        s.close()
    assert path.read_bytes() == data
    assert sorted(p.name for p in path.parent.iterdir()) == [name]  # no temporary left either


def test_save_says_the_path_it_wrote_and_the_autosave_spares_a_foreign_file(opened, tmp_path):
    r = opened.post("/api/sketch/save", json={"sketch": a_sketch()}, headers=H)
    assert r.status_code == 200
    written = tmp_path / "work" / "sketch.json"
    assert r.json()["path"] == str(written.resolve()) and written.read_text() == r.json()["text"]
    auto = tmp_path / "work" / "sketch.autosave.json"
    auto.write_text("not mine to replace\n")
    r = opened.put("/api/sketch/current", json={"sketch": a_sketch()}, headers=H)
    assert r.status_code == 422 and r.json()["error"].startswith(f"autosave: {auto}: exists and is not a sketch file")
    assert auto.read_text() == "not mine to replace\n"


# -- two tabs --------------------------------------------------------------------------------------


def test_another_tabs_change_is_a_conflict_not_silently_overwritten(opened):
    start = opened.get("/api/session", headers=H).json()["revision"]
    mine, theirs = a_sketch(), a_sketch(target=[[44, 10], [58, 24], [44, 38]])
    r = opened.put("/api/sketch/current", json={"sketch": mine, "base": start}, headers=tab("A"))
    assert r.status_code == 200 and r.json()["revision"] == start + 1
    # A again, from its own newer revision, and from an older one (its own changes in flight)
    assert opened.put("/api/sketch/current", json={"sketch": mine, "base": start + 1}, headers=tab("A")).status_code == 200
    assert opened.put("/api/sketch/current", json={"sketch": mine, "base": start}, headers=tab("A")).status_code == 200
    now = opened.get("/api/sketch/revision", headers=H).json()
    assert now == {"revision": start + 3, "writer": "A"}
    # B read the work at `start`: its change is refused, and A's stays
    r = opened.put("/api/sketch/current", json={"sketch": theirs, "base": start}, headers=tab("B"))
    assert r.status_code == 409 and r.json()["revision"] == start + 3 and r.json()["writer"] == "A"
    assert opened.get("/api/session", headers=H).json()["current"]["sketch"] == mine
    r = opened.post("/api/sketch/save", json={"sketch": theirs, "base": start}, headers=tab("B"))
    assert r.status_code == 409
    # B chose to keep its own: it writes from the revision it was told
    r = opened.put("/api/sketch/current", json={"sketch": theirs, "base": start + 3}, headers=tab("B"))
    assert r.status_code == 200
    assert opened.get("/api/session", headers=H).json()["current"]["sketch"] == theirs
    # and now A is the one told
    assert opened.put("/api/sketch/current", json={"sketch": mine, "base": start + 3}, headers=tab("A")).status_code == 409


def test_opening_other_pictures_is_a_change_the_other_tabs_hear_of(opened, files):
    session = opened.app.state.session
    base = opened.get("/api/session", headers=H).json()["revision"]
    session.open_files(files["shaded"])
    r = opened.put("/api/sketch/current", json={"sketch": a_sketch(), "base": base}, headers=tab("A"))
    assert r.status_code == 409 and r.json()["writer"] == "(opened pictures)"


# -- Apply: a job with progress, cancellable ---------------------------------------------------------


def test_stage_fraction_follows_the_pipelines_stages():
    assert stage_fraction("light: estimating light and material from the strokes") == 0.0
    first = stage_fraction("constraints: step 1/2: curves and constraint samples")
    fit = stage_fraction("fit: step 1/2: fitting the field (80 samples)")
    second = stage_fraction("compose: step 2/2: seam mask")
    assert first == 0.0 < fit < 0.5 < second < 0.99
    assert stage_fraction("relight: relighting the whole picture under the new light") == 0.97
    assert stage_fraction("light: again", last=0.4) == 0.4  # never backwards


def test_a_job_that_is_cancelled_stops_at_its_next_progress_call():
    calls = []

    def run(progress):
        for k in range(1000):
            progress(f"fit: step 1/1: {k}")
            calls.append(k)
            time.sleep(0.005)
        return {"never": True}

    job = Job(run, lambda exc: (500, str(exc), [])).start()
    while not calls:
        time.sleep(0.005)
    assert job.status()["state"] == "running" and job.status()["stage"].startswith("fit: step 1/1")
    job.cancel()
    assert job.wait(10) and job.state == "cancelled" and len(calls) < 1000
    assert "answer" not in job.status()
    failing = Job(lambda progress: 1 / 0, lambda exc: (500, f"bug: {type(exc).__name__}", ["x"])).start()
    failing.wait(10)
    assert failing.status() | {} == failing.status() and failing.status()["state"] == "failed"
    assert failing.status()["error"] == "bug: ZeroDivisionError" and failing.status()["status"] == 500
    assert isinstance(Cancelled(), Exception)


def poll(client, job_id, until=("done", "failed", "cancelled"), timeout=120):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = client.get(f"/api/jobs/{job_id}", headers=H).json()
        if st["state"] in until:
            return st
        time.sleep(0.02)
    raise AssertionError(f"job {job_id} still {st}")


def test_apply_job_gives_applys_answer_with_progress(opened):
    r = opened.post("/api/jobs/apply", json={"sketch": lit_sketch()}, headers=tab("A"))
    assert r.status_code == 200 and r.json()["state"] == "running" and "answer" not in r.json()
    st = poll(opened, r.json()["id"])
    assert st["state"] == "done" and st["fraction"] == 1.0 and st["seconds"] > 0
    direct = opened.post("/api/apply", json={"sketch": lit_sketch()}, headers=tab("A")).json()
    assert st["answer"]["kind"] == "full" and st["answer"]["report"]["mode"] == direct["report"]["mode"] == "relit"
    assert st["answer"]["png"] == direct["png"]
    assert opened.get("/api/jobs/nope", headers=H).status_code == 404
    # a sketch with problems: the job fails with the problems, as /api/apply answers them
    bad = a_sketch(target=[[20, 20], [30, 24], [40, 20]])
    st = poll(opened, opened.post("/api/jobs/apply", json={"sketch": bad}, headers=H).json()["id"])
    assert st["state"] == "failed" and st["status"] == 422 and any("of L" in p for p in st["problems"])


def test_apply_job_cancelled_keeps_the_results_as_they_were(opened, monkeypatch):
    from rgbnwarp import warp as pipeline

    started = threading.Event()
    real = pipeline.run._Clock.start

    def slow_start(self, stage, detail=""):
        started.set()
        time.sleep(0.15)  # each stage takes a while: time to cancel
        return real(self, stage, detail)

    monkeypatch.setattr(pipeline.run._Clock, "start", slow_start)
    session = opened.app.state.session
    before = dict(session._results)
    job = opened.post("/api/jobs/apply", json={"sketch": lit_sketch()}, headers=tab("A")).json()
    assert started.wait(30)
    r = opened.post(f"/api/jobs/{job['id']}/cancel", headers=H)
    assert r.status_code == 200 and r.json()["cancelling"] is True
    st = poll(opened, job["id"])
    assert st["state"] == "cancelled" and "answer" not in st
    assert session._results == before
    # the session is free again: a preview runs
    monkeypatch.setattr(pipeline.run._Clock, "start", real)
    assert opened.post("/api/preview", json={"sketch": lit_sketch()}, headers=tab("A")).status_code == 200


# -- messages: full-picture pixels, the page's words ----------------------------------------------


def test_page_words_map_positions_lengths_and_counts_and_name_no_parameter():
    text = ("steps[0].target: the start of L (9.5, 4.5) is 3.2 px from the ROI boundary (snap_distance 1.5 px); "
            "redraw L so that it starts on the ROI, or raise snap_distance")
    full = page_words(text, (0.5, 0.25))
    assert full == ("steps[0].target: the start of L (19.5, 19.5) is 8.5 px from the ROI boundary (snapping "
                    "distance 4.0 px); redraw L so that it starts on the ROI, or drag that end onto the ROI "
                    "(Handles, G)")
    assert page_words("the warp folds over at 30 pixels of the target region", (0.5, 0.5)) == \
        "the warp folds over at about 120 pixels of the target region"
    assert "snap_distance" not in page_words("(snap_distance 2.0 px)")
    assert "spacing" not in page_words("steps[0]: the sampling asks for about 9000 samples (at most 4000); raise "
                                       "spacing (now 1 px) and fixed_spacing (now 2 px) or lower density")


def test_a_previews_problems_are_in_full_picture_pixels_like_applys(opened):
    session = opened.app.state.session
    session.small, session.small_scale = reduce_rgbn(session.rgbn, 32)  # a preview at half size
    assert session.small_scale == (0.5, 0.5)
    bad = a_sketch(target=[[56, 4], [60, 24], [44, 38]])  # L starts 12 px off the ROI (20..44 x 10..38)
    pre = opened.post("/api/preview", json={"sketch": bad}, headers=H).json()
    full = opened.post("/api/apply", json={"sketch": bad}, headers=H).json()
    # the preview says what Apply says: the curves are checked on the full picture's pixels
    assert pre["problems"] == full["problems"]
    assert "the start of L (56.0, 4.0) is" in pre["problems"][0] and "snap_distance" not in pre["problems"][0]


# -- rgbnwarp edit FOLDER: the demo's own output, saved back ---------------------------------------------


def edit_in_process(monkeypatch, capsys, argv):
    """Run `rgbnwarp edit ...` up to the server (not started): (exit code, session, stderr)."""
    import rgbnwarp.apps.server as server_pkg
    from rgbnwarp.apps.cli import main

    seen = {}

    def fake_serve(session, **kwargs):
        seen["session"] = session
        return 0

    monkeypatch.setattr(server_pkg, "serve", fake_serve)
    code = main(["edit", "--no-browser", *argv])
    return code, seen.get("session"), capsys.readouterr().err


def test_edit_opens_the_demos_folder_and_saves_back_to_its_sketch(tmp_path, monkeypatch, capsys):
    from rgbnwarp.apps.demo import run_demo

    out = tmp_path / "D"
    run_demo(out)
    before = (out / "sketch.json").read_text()
    code, session, err = edit_in_process(monkeypatch, capsys, [str(out)])
    try:
        assert code == 0, err
        assert session.sketch_path == out / "sketch.json" and session.info()["sketch"] is not None
        assert (f"rgbnwarp: Save writes {(out / 'sketch.json').resolve()}; unsaved work is autosaved to "
                f"{(out / 'sketch.autosave.json').resolve()}") in err
        sk = session.sketch_from_json(session.info()["sketch"])
        text, written = session.save_sketch(sk)
        assert written == str((out / "sketch.json").resolve()) and S.load(out / "sketch.json") == S.loads(before)
    finally:
        session.close()
    # a folder without a sketch: Save writes FOLDER/sketch.json
    (out / "sketch.json").unlink()
    code, session, err = edit_in_process(monkeypatch, capsys, [str(out)])
    session.close()
    assert code == 0 and session.sketch_path == out / "sketch.json" and "Save writes" in err


def test_edit_says_which_autosave_it_restored(tmp_path, monkeypatch, capsys, files):
    sketch = tmp_path / "mine.json"
    sketch.write_text(S.dumps(S.loads(json.dumps(a_sketch()))))
    auto = tmp_path / "mine.autosave.json"
    auto.write_text(json.dumps(a_sketch(target=[[44, 10], [60, 24], [44, 38]])))
    t = time.time()
    os.utime(sketch, (t - 100, t - 100))
    code, session, err = edit_in_process(monkeypatch, capsys, [
        "--shaded", str(files["shaded"]), "--albedo", str(files["albedo"]), "--normals", str(files["normals"]),
        "--sketch", str(sketch)])
    session.close()
    assert code == 0
    assert f"rgbnwarp: restored unsaved work from {auto} (newer than {sketch}); Save keeps it" in err


@pytest.mark.parametrize("name, data", [("notes.txt", b"shopping\n"), ("sketch.webp", b"RIFF....WEBP"),
                                        ("old.bmp", b"BM" + bytes(20))])
def test_edit_refuses_a_sketch_file_that_is_not_one(tmp_path, monkeypatch, capsys, files, name, data):
    path = tmp_path / name
    path.write_bytes(data)
    code, session, err = edit_in_process(monkeypatch, capsys, ["--shaded", str(files["shaded"]),
                                                               "--sketch", str(path)])
    assert code == 2 and session is None and err.count("\n") == 1 and "Traceback" not in err
    assert f"--sketch {path}" in err and ("is not a sketch file" in err or "Save would replace it" in err)
    assert path.read_bytes() == data


def test_session_refuses_a_non_integer_base(opened):
    r = opened.put("/api/sketch/current", json={"sketch": a_sketch(), "base": "7"}, headers=H)
    assert r.status_code == 422 and "base" in r.json()["error"]
    with pytest.raises(InputError, match="base: the revision the page works on must be an integer"):
        opened.app.state.session.check_revision("A", True)
    assert np.isfinite(opened.get("/api/sketch/revision", headers=H).json()["revision"])
