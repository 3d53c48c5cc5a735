"""The editor's live-preview path: the raw frame, the kept residue split, one-thread kernels,
the preview in a worker thread, and Nagle's algorithm off on the editor's socket.

Speed is measured by ``python -m rgbnwarp.apps.server.latency`` (README); these tests pin what
the faster path must keep: the same pictures, numbers and errors as before.
"""

from __future__ import annotations

import base64
import json
import socket
import struct
import threading

import cv2
import numpy as np
import pytest
from test_server import TOKEN, H, files, lit_sketch, session  # noqa: F401 - fixtures are used by name

from rgbnwarp import warp as pipeline
from rgbnwarp import light as SH
from rgbnwarp import sketch as S
from rgbnwarp.errors import InputError
from rgbnwarp.apps.server import bind, create_app
from rgbnwarp.apps.server import session as session_mod

pytest.importorskip("fastapi")


@pytest.fixture
def opened(session, files):  # noqa: F811
    from fastapi.testclient import TestClient

    session.open_files(files["shaded"], files["albedo"], files["normals"])
    return TestClient(create_app(session, TOKEN), base_url="http://127.0.0.1")


def read_frame(content):
    """(JSON part, (H, W, 4) uint8 RGBA) of a raw preview frame, as static/net.js reads it."""
    (n,) = struct.unpack("<I", content[:4])
    head = json.loads(content[4:4 + n].decode("utf-8"))
    rgba = np.frombuffer(content[4 + n:], np.uint8).reshape(head["height"], head["width"], 4)
    return head, rgba


def test_raw_frame_holds_the_png_answers_picture_and_words(opened):
    body = {"sketch": lit_sketch(), "view": "residue"}
    as_png = opened.post("/api/preview", json=body, headers=H)
    raw = opened.post("/api/preview", json={**body, "image_format": "raw"}, headers=H)
    assert raw.status_code == 200 and raw.headers["content-type"] == "application/octet-stream"
    head, rgba = read_frame(raw.content)
    png = as_png.json()
    png_picture = cv2.cvtColor(cv2.imdecode(np.frombuffer(base64.b64decode(png.pop("png")), np.uint8),
                                            cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(rgba[:, :, :3], png_picture)  # PNG is lossless: the same codes
    assert np.all(rgba[:, :, 3] == 255)
    assert (head["width"], head["height"]) == (png_picture.shape[1], png_picture.shape[0])
    for key in ("kind", "view", "scale", "lighting", "notes", "problems"):
        assert head[key] == png[key]
    assert head["report"]["samples"] == png["report"]["samples"]
    # the kept picture serves the view switch too
    r = opened.get(f"/api/view/{head['result_id']}/residue.png", headers=H)
    decoded = cv2.cvtColor(cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(decoded, rgba[:, :, :3])


def test_preview_refusals_are_the_same_words_on_the_fast_path(opened):
    r = opened.post("/api/preview", json={"sketch": lit_sketch(), "image_format": "jpeg"}, headers=H)
    assert r.status_code == 422 and "image_format: 'png' or 'raw'" in r.json()["error"]
    r = opened.post("/api/preview", content=b"{not json", headers={**H, "Content-Type": "application/json"})
    assert r.status_code == 422 and "not readable JSON" in r.json()["error"]
    r = opened.post("/api/preview", json=[1, 2], headers=H)
    assert r.status_code == 422 and "must be a JSON object" in r.json()["error"]
    bad = lit_sketch()
    bad["steps"][0]["target"] = []
    r = opened.post("/api/preview", json={"sketch": bad, "image_format": "raw"}, headers=H)
    assert r.status_code == 422 and any("steps[0].target: is empty" in p for p in r.json()["problems"])


def test_a_preview_waits_for_a_running_computation(opened):
    """While the session computes (another tab's Apply), a preview waits for it in its worker
    thread and then gives the same answer."""
    session = opened.app.state.session
    first = opened.post("/api/preview", json={"sketch": lit_sketch()}, headers=H).json()
    held, done = threading.Event(), threading.Event()

    def computing():  # another request holding the session (its lock is re-entrant: per thread)
        with session._lock:
            held.set()
            done.wait(0.3)

    other = threading.Thread(target=computing)
    other.start()
    held.wait()
    try:
        second = opened.post("/api/preview", json={"sketch": lit_sketch()}, headers=H).json()
    finally:
        done.set()
        other.join()
    assert second["png"] == first["png"] and second["result_id"] != first["result_id"]
    assert session._lock.acquire(blocking=False)  # given back
    session._lock.release()


def test_the_kept_residue_split_gives_the_pictures_computed_without_it(opened):
    session = opened.app.state.session
    sk = session.sketch_from_json(lit_sketch())
    light = session.estimated_lighting(sk.light)
    small = session.small
    run = session_mod.scale_sketch(sk, session.small_scale)
    split = session._preview_split(light)
    assert session._preview_split(light) is split  # kept for the next preview
    keep = split.copy()
    with_split = pipeline.warp(small, run, lighting=light, field_step=2, initial_split=split)
    without = pipeline.warp(small, run, lighting=light, field_step=2)
    for name in ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "residue_split"):
        np.testing.assert_array_equal(getattr(with_split, name), getattr(without, name), err_msg=name)
    np.testing.assert_array_equal(split, keep)  # never modified
    np.testing.assert_array_equal(split, SH.split_residue(small.shaded, small.albedo, small.normals,
                                                          light, small.mask))
    # the page's answer is that picture
    r = opened.post("/api/preview", json={"sketch": lit_sketch(), "image_format": "raw"}, headers=H)
    _, rgba = read_frame(r.content)
    from rgbnwarp.apps.server.views import srgb8

    np.testing.assert_array_equal(rgba[:, :, :3], srgb8(without.result))
    # another light is another split
    import dataclasses

    other = dataclasses.replace(light, direction=np.array([0.0, 0.6, 0.8]))
    again = session._preview_split(other)
    assert again is not split and not np.array_equal(again, split)


def test_initial_split_is_checked(opened):
    session = opened.app.state.session
    sk = session.sketch_from_json(lit_sketch())
    light = session.estimated_lighting(sk.light)
    small = session.small
    run = session_mod.scale_sketch(sk, session.small_scale)
    with pytest.raises(InputError, match=r"initial_split must have shape \(48, 64, 12\)"):
        pipeline.warp(small, run, lighting=light, initial_split=np.zeros((4, 4, 12), np.float32))
    with pytest.raises(InputError, match="initial_split needs the lighting it was computed under"):
        pipeline.warp(small, run, initial_split=np.zeros((48, 64, 12), np.float32))


def test_preview_kernels_run_on_one_thread_and_apply_on_all(opened, monkeypatch):
    import numba

    seen = []
    real = pipeline.warp

    def spy(*args, **kwargs):
        seen.append(numba.get_num_threads())
        return real(*args, **kwargs)

    monkeypatch.setattr(pipeline, "warp", spy)
    threads = numba.get_num_threads()
    opened.post("/api/preview", json={"sketch": lit_sketch()}, headers=H).raise_for_status()
    opened.post("/api/apply", json={"sketch": lit_sketch()}, headers=H).raise_for_status()
    assert seen == [1, threads]
    monkeypatch.setattr(session_mod, "SERIAL_PREVIEW_PIXELS", 100)  # a preview copy larger than that
    opened.post("/api/preview", json={"sketch": lit_sketch()}, headers=H).raise_for_status()
    assert seen[-1] == threads
    with session_mod._serial_kernels(True):
        assert numba.get_num_threads() == 1
    assert numba.get_num_threads() == threads  # given back


def test_editor_socket_turns_nagle_off():
    """asyncio sets TCP_NODELAY only on sockets made with proto IPPROTO_TCP; with Nagle on, a
    preview answer smaller than one segment waited ~40 ms for the client's delayed ACK."""
    sock = bind("127.0.0.1", 0)
    try:
        assert sock.proto == socket.IPPROTO_TCP
        assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
        client = socket.create_connection(sock.getsockname())
        conn, _ = sock.accept()
        assert conn.proto == socket.IPPROTO_TCP  # what asyncio's transport checks
        conn.close()
        client.close()
    finally:
        sock.close()


def test_sketch_round_trip_unchanged(opened):
    """The preview stores the sketch the page sent (full-resolution pixels), as before."""
    r = opened.post("/api/preview", json={"sketch": lit_sketch(), "image_format": "raw"}, headers=H)
    head, _ = read_frame(r.content)
    res = opened.app.state.session.get_result(head["result_id"])
    assert res.sketch == S.loads(json.dumps(lit_sketch()))


@pytest.mark.slow
def test_latency_tool_prints_its_table(capsys):
    """The measurement itself runs (without the browser: that part is the README's command)."""
    from rgbnwarp.apps.server import latency

    assert latency.main(["--size", "64", "--repeat", "2", "--warmup", "1", "--load", "0"]) == 0
    out = capsys.readouterr().out
    assert "preview latency, demo scene 64x64, preview picture 64x64" in out
    assert "| http round trip" in out and "|   of which server" in out and "|   server CPU time" in out


def test_a_light_the_strokes_cannot_give_is_not_estimated_again_each_preview(session, files, tmp_path,  # noqa: F811
                                                                           monkeypatch):
    from fastapi.testclient import TestClient

    mask = np.zeros((48, 64), np.uint8)
    cv2.circle(mask, (32, 24), 20, 255, -1)
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    session.open_files(files["shaded"], files["albedo"], files["normals"], tmp_path / "mask.png")
    client = TestClient(create_app(session, TOKEN), base_url="http://127.0.0.1")
    calls = []
    real = SH.estimate_lighting
    monkeypatch.setattr("rgbnwarp.warp.run.estimate_lighting",  # (where the warp binds it)
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    sk = lit_sketch()
    sk["light"]["midtone"] = [[[1, 1], [3, 1]]]  # in the corner, off the mask
    words = []
    for _ in range(3):
        r = client.post("/api/preview", json={"sketch": sk, "image_format": "raw"}, headers=H)
        head, _ = read_frame(r.content)
        assert head["report"]["mode"] == "color"
        words.append([w for w in head["report"]["warnings"] if w.startswith("light not estimated")])
    assert len(calls) == 1 and words[0] and words[0] == words[1] == words[2]
