"""The editor's server (rgbnwarp.apps.server): token, static files, uploads, sketches, the CLI.

These run in-process with FastAPI's TestClient; the browser tests are in
tests/test_editor_browser*.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.request
import warnings

import cv2
import numpy as np
import pytest

from rgbnwarp import io as B
from rgbnwarp import sketch as S
from rgbnwarp.errors import InputError
from rgbnwarp.apps.server import EditorSession, create_app, is_loopback
from rgbnwarp.apps.server.session import find_inputs
from rgbnwarp.apps.server.rendering import reduce_rgbn, scale_sketch

with warnings.catch_warnings():
    # Starlette warns (a UserWarning subclass) that it prefers httpx2 when it finds
    # httpx; the client works the same with either.
    warnings.filterwarnings("ignore", message=r".*starlette\.testclient.*httpx2", category=UserWarning)
    from fastapi.testclient import TestClient

TOKEN = "test-token-123"
H = {"X-RGBNWarp-Token": TOKEN}


def sphere_rgbn(h=48, w=64):
    """A lit sphere: albedo, normals (OpenGL frame), shaded, all as linear arrays."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    cx, cy, r = (w - 1) / 2, (h - 1) / 2, 0.45 * min(h, w)
    u, v = (xx - cx) / r, -(yy - cy) / r  # y up in the normal frame
    rr = u**2 + v**2
    inside = rr < 1
    n = np.zeros((h, w, 3))
    n[..., 0], n[..., 1] = np.where(inside, u, 0), np.where(inside, v, 0)
    n[..., 2] = np.where(inside, np.sqrt(np.clip(1 - rr, 0, 1)), 1)
    albedo = np.full((h, w, 3), 0.6)
    albedo[..., 1] = 0.4 + 0.2 * (xx / w)
    d = np.array([0.3, 0.4, 0.866])
    shaded = albedo * (0.1 + 0.8 * np.clip(n @ d, 0, None))[..., None]
    # a glossy spot where lit_sketch's highlight stroke is (a highlight stroke on a matte sphere
    # is a misplaced stroke, and the light's confidence says so)
    h = (d + [0.0, 0.0, 1.0]) / np.linalg.norm(d + [0.0, 0.0, 1.0])
    shaded = shaded + np.where(inside, 0.3 * np.clip(n @ h, 0, None) ** 40, 0.0)[..., None]
    return albedo.astype(np.float32), n.astype(np.float32), shaded.astype(np.float32)


@pytest.fixture
def files(tmp_path):
    albedo, normals, shaded = sphere_rgbn()
    paths = {}
    for name, arr in (("albedo", albedo), ("normals", normals), ("shaded", shaded)):
        paths[name] = tmp_path / f"{name}.npy"
        np.save(paths[name], arr)
    return paths


@pytest.fixture
def session(tmp_path):
    s = EditorSession(sketch_path=tmp_path / "out" / "sketch.json", max_upload_bytes=50_000)
    yield s
    s.close()


@pytest.fixture
def client(session):
    with TestClient(create_app(session, TOKEN), base_url="http://127.0.0.1") as c:
        yield c


def a_sketch(roi=None, target=None, **light):
    roi = [[20, 10], [44, 10], [44, 38], [20, 38]] if roi is None else roi
    target = [[44, 10], [54, 24], [44, 38]] if target is None else target
    d = {"format": "rgbnwarp.sketch", "version": 1,
         "steps": [{"roi": roi, "target": target, "skeletons": [], "split_points": [], "fixed": "auto"}]}
    if light:
        d["light"] = light
    return d


# -- access ------------------------------------------------------------------------------


def test_api_without_token_is_refused(client):
    r = client.get("/api/session")
    assert r.status_code == 401
    assert "missing access token" in r.json()["error"]


def test_api_with_wrong_token_is_refused(client):
    for headers in ({"X-RGBNWarp-Token": "nope"}, {"X-RGBNWarp-Token": TOKEN + "x"}):
        r = client.get("/api/session", headers=headers)
        assert r.status_code == 403
        assert "wrong access token" in r.json()["error"]
    assert client.get("/api/session?token=wrong").status_code == 403
    # every API route is guarded, not only /api/session
    assert client.post("/api/preview", json={"sketch": a_sketch()}).status_code == 401
    assert client.put("/api/upload/shaded?filename=a.png", content=b"x").status_code == 401
    assert client.post("/api/sketch/save", json={"sketch": a_sketch()}, headers={"X-RGBNWarp-Token": "x"}).status_code == 403


def test_api_with_token_in_header_or_query(client):
    assert client.get("/api/session", headers=H).json()["open"] is False
    assert client.get(f"/api/session?token={TOKEN}").status_code == 200


def test_random_token_when_none_given(session):
    app1, app2 = create_app(session), create_app(session)
    assert len(app1.state.token) >= 24 and app1.state.token != app2.state.token


def test_page_and_static_files_are_served(client):
    r = client.get("/")
    assert r.status_code == 200 and "<canvas" in r.text
    assert "script-src 'self'" in r.headers["content-security-policy"]
    for name, kind in (("main.js", "javascript"), ("model.js", "javascript"), ("editor.css", "css")):
        r = client.get(f"/static/{name}")
        assert r.status_code == 200 and kind in r.headers["content-type"]


@pytest.mark.parametrize("path", [
    "/static/../app.py", "/static/%2e%2e/app.py", "/static/..%2fapp.py", "/static/%2e%2e%2f__init__.py",
    "/static/..%2f..%2f..%2fpyproject.toml", "/static/app.py", "/static/%2fetc%2fpasswd",
    "/static/..\\app.py", "/static/sub%2f..%2f..%2fapp.py", "/../../etc/passwd",
])
def test_dot_dot_paths_are_404(client, path):
    r = client.get(path)
    assert r.status_code == 404
    assert "def " not in r.text and "root:" not in r.text


def test_result_and_view_names_are_not_paths(client):
    for path in (f"/api/view/..%2f..%2fsession.py/result.png?token={TOKEN}",
                 f"/api/export/..%2fapp.py/result?token={TOKEN}",
                 f"/api/image/..%2f..%2fapp.py.png?token={TOKEN}"):
        assert client.get(path).status_code == 404


def test_is_loopback():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.2")


# -- uploads -------------------------------------------------------------------------------


def npy_bytes(arr):
    import io

    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def test_oversized_upload_is_refused(client, session):
    big = b"\0" * (session.max_upload_bytes + 1)
    r = client.put("/api/upload/shaded?filename=big.png", content=big, headers=H)
    assert r.status_code == 413
    assert "larger than the limit" in r.json()["error"]
    assert "--max-upload-mb" in r.json()["error"]

    def chunks():  # no Content-Length: the stream itself is counted
        for _ in range(3):
            yield b"\0" * (session.max_upload_bytes // 2)

    r = client.put("/api/upload/shaded?filename=big.png", content=chunks(), headers=H)
    assert r.status_code == 413
    assert not list((session._workdir / "uploads").glob("*")) if (session._workdir / "uploads").exists() else True


def test_upload_names_are_chosen_by_the_server(client, session):
    r = client.put("/api/upload/shaded?filename=../../evil.npy", content=npy_bytes(np.zeros((4, 4, 3), np.float32)), headers=H)
    assert r.status_code == 200
    stored = list((session._workdir / "uploads").iterdir())
    assert [p.name for p in stored] == ["shaded.npy"]
    assert not (session._workdir.parent / "evil.npy").exists()


def test_upload_of_unknown_type_or_slot_is_refused(client):
    r = client.put("/api/upload/shaded?filename=notes.txt", content=b"hello", headers=H)
    assert r.status_code == 422 and "unsupported file type" in r.json()["error"]
    r = client.put("/api/upload/passwd?filename=a.png", content=b"hello", headers=H)
    assert r.status_code == 422 and "unknown slot" in r.json()["error"]


def test_uploaded_rgbn_opens(client):
    albedo, normals, shaded = sphere_rgbn()
    client.post("/api/upload/reset", headers=H)
    for slot, arr in (("albedo", albedo), ("normals", normals), ("shaded", shaded)):
        assert client.put(f"/api/upload/{slot}?filename={slot}.npy", content=npy_bytes(arr), headers=H).status_code == 200
    r = client.post("/api/open/upload", json={"colorspace": None, "normals_y": "up"}, headers=H)
    assert r.status_code == 200, r.text
    info = r.json()
    assert (info["width"], info["height"], info["has_normals"]) == (64, 48, True)
    png = client.get("/api/image/original.png", headers=H)
    pic = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_COLOR)
    assert pic.shape == (48, 64, 3)


def test_upload_with_albedo_but_no_normals_says_what_is_missing(client):
    client.post("/api/upload/reset", headers=H)
    _, _, shaded = sphere_rgbn()
    client.put("/api/upload/shaded?filename=s.npy", content=npy_bytes(shaded), headers=H)
    client.put("/api/upload/albedo?filename=a.npy", content=npy_bytes(shaded), headers=H)
    r = client.post("/api/open/upload", json={}, headers=H)
    assert r.status_code == 422
    assert "upload the normals too" in r.json()["error"]


def test_broken_upload_error_names_the_users_file_not_the_servers(client, session):
    client.post("/api/upload/reset", headers=H)
    client.put("/api/upload/shaded?filename=holiday.png", content=b"not a png at all", headers=H)
    r = client.post("/api/open/upload", json={}, headers=H)
    assert r.status_code == 422
    assert "holiday.png" in r.json()["error"]
    assert str(session._workdir) not in r.json()["error"]


# -- sketches ------------------------------------------------------------------------------


def test_bad_sketch_text_gives_readable_problems(client):
    r = client.post("/api/sketch/parse", content=b"{not json", headers=H)
    assert r.status_code == 422
    assert "not valid JSON" in r.json()["error"]
    bad = a_sketch()
    bad["version"] = 7
    bad["steps"][0]["roi"] = [[1, 1], [2, 2]]
    bad["steps"][0]["colour"] = "red"
    r = client.post("/api/sketch/parse", content=json.dumps(bad).encode(), headers=H)
    assert r.status_code == 422
    problems = r.json()["problems"]
    assert any("version" in p and "not supported" in p for p in problems)
    assert any("unknown key 'colour'" in p for p in problems)


def test_bad_sketch_in_preview_gives_readable_problems(client, files):
    client.app.state.session.open_files(files["shaded"], files["albedo"], files["normals"])
    sk = a_sketch(target=[])
    r = client.post("/api/preview", json={"sketch": sk}, headers=H)
    assert r.status_code == 422
    assert any("steps[0].target: is empty" in p for p in r.json()["problems"])
    r = client.post("/api/preview", json={"sketch": "roi please"}, headers=H)
    assert r.status_code == 422 and "JSON object" in r.json()["error"]
    r = client.post("/api/preview", json=[1, 2], headers=H)
    assert r.status_code == 422 and "must be a JSON object" in r.json()["error"]


def test_preview_without_a_picture_says_open_one(client):
    r = client.post("/api/preview", json={"sketch": a_sketch()}, headers=H)
    assert r.status_code == 422
    assert "no picture is open" in r.json()["error"]


def test_sketch_save_writes_the_named_file_canonically(client, session):
    sk = a_sketch(highlight=[[[30, 20], [31, 21]]], midtone=[[[25, 30], [28, 30]]], brush_radius=2.5)
    r = client.post("/api/sketch/save", json={"sketch": sk}, headers=H)
    assert r.status_code == 200, r.text
    data = r.json()
    assert data["path"] == str(session.sketch_path)
    assert session.sketch_path.read_text() == data["text"]
    assert S.loads(data["text"]) == S.loads(json.dumps(sk))
    r = client.post("/api/sketch/parse", content=data["text"].encode(), headers=H)
    assert r.json()["sketch"] == json.loads(data["text"])


def test_sketch_named_at_start_is_offered_to_the_page(tmp_path, files):
    path = tmp_path / "start.json"
    path.write_text(json.dumps(a_sketch()))
    s = EditorSession(sketch_path=path)
    try:
        s.open_files(files["shaded"], files["albedo"], files["normals"])
        s.load_initial_sketch()
        info = s.info()
        assert info["sketch"]["steps"][0]["target"] == [[44.0, 10.0], [54.0, 24.0], [44.0, 38.0]]
        path.write_text("{}")
        s.load_initial_sketch()
        assert s.info()["sketch"] is None and any("missing key" in p for p in s.info()["problems"])
    finally:
        s.close()


# -- preview reduction -------------------------------------------------------------------------


def test_reduce_rgbn_keeps_unit_normals_and_aligns_coordinates(files):
    rgbn = B.load_rgbn(files["albedo"], files["normals"], files["shaded"])
    small, (sx, sy) = reduce_rgbn(rgbn, 32)
    assert small.shape == (24, 32) and (sx, sy) == (0.5, 0.5)
    norm = np.linalg.norm(small.normals[small.mask], axis=1)
    np.testing.assert_allclose(norm, 1.0, atol=1e-5)
    assert reduce_rgbn(rgbn, 64)[0] is rgbn
    sk = S.loads(json.dumps(a_sketch(highlight=[[[30, 20]]], brush_radius=4.0)))
    small_sk = scale_sketch(sk, (sx, sy))
    # pixel areas stay aligned: the full picture's [-0.5, W - 0.5] maps onto the small one's
    np.testing.assert_allclose(small_sk.steps[0].roi[0], [(20 + 0.5) * 0.5 - 0.5, (10 + 0.5) * 0.5 - 0.5])
    assert small_sk.light.brush_radius == 2.0
    assert scale_sketch(small_sk, (2.0, 2.0)) == sk


def test_find_inputs_in_a_folder(tmp_path, files):
    folder = tmp_path / "scene"
    folder.mkdir()
    for name in ("albedo", "normals", "shaded"):
        (folder / f"{name}.npy").write_bytes(files[name].read_bytes())
    (folder / "sketch.json").write_text(json.dumps(a_sketch()))
    found = find_inputs(folder)
    assert found["shaded"].name == "shaded.npy" and found["normals"].name == "normals.npy"
    assert found["sketch"].name == "sketch.json" and found["mask"] is None
    (folder / "shaded.npy").unlink()
    with pytest.raises(InputError, match="holds no shaded picture"):
        find_inputs(folder)
    with pytest.raises(InputError, match="is not a folder"):
        find_inputs(tmp_path / "missing")


# -- the command ---------------------------------------------------------------------------------


def run_edit(args, timeout=60):
    """Start `rgbnwarp edit`, return (process, first stdout line)."""
    proc = subprocess.Popen([sys.executable, "-m", "rgbnwarp", "edit", "--no-browser", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline().strip()
    return proc, line


def stop(proc):
    """Stop the server; return what it wrote on stderr."""
    proc.terminate()
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:  # pragma: no cover - a stuck server
        proc.kill()
        _, err = proc.communicate()
    return err


def get(url, retries=50):
    for i in range(retries):
        try:
            with urllib.request.urlopen(url, timeout=10) as r:
                return r.status, r.read()
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read()
        except OSError:
            time.sleep(0.1)
    raise AssertionError(f"server at {url} never answered")


@pytest.mark.subprocess
def test_edit_prints_the_url_first_and_serves_with_the_token(files):
    proc, line = run_edit(["--shaded", str(files["shaded"]), "--albedo", str(files["albedo"]),
                           "--normals", str(files["normals"])])
    try:
        assert line.startswith("http://127.0.0.1:") and "/?token=" in line
        base, token = line.split("/?token=")
        status, body = get(f"{base}/api/session?token={token}")
        assert status == 200 and json.loads(body)["width"] == 64
        status, _ = get(f"{base}/api/session?token=guess")
        assert status == 403
        status, body = get(line)
        assert status == 200 and b"<canvas" in body
    finally:
        err = stop(proc)
    assert "warning" not in err


@pytest.mark.subprocess
def test_edit_on_another_host_warns(files):
    proc, line = run_edit(["--host", "0.0.0.0", "--shaded", str(files["shaded"])])
    try:
        assert "/?token=" in line
        get(line)
    finally:
        err = stop(proc)
    assert "warning: the editor listens on 0.0.0.0" in err


@pytest.mark.subprocess
def test_edit_bad_arguments_exit_2_with_one_line(files, tmp_path):
    for args, message in (
        (["--albedo", str(files["albedo"])], "--shaded is required"),
        ([str(tmp_path), "--demo"], "not several"),  # a FOLDER with --shaded: the flag overrides
        ([str(tmp_path / "nowhere")], "nowhere: no such folder or file"),
        (["--port", "70000"], "is not a port number"),
    ):
        proc = subprocess.run([sys.executable, "-m", "rgbnwarp", "edit", "--no-browser", *args],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (args, proc.stderr)
        assert message in proc.stderr and "Traceback" not in proc.stderr
        assert proc.stdout == ""


# -- previews, results, views, exports -------------------------------------------------------------


def lit_sketch():
    """A bulge of the sphere's right side with light strokes on it (64 x 48 picture)."""
    return a_sketch(roi=[[32, 8], [44, 12], [52, 24], [44, 36], [32, 40], [36, 24]],
                    target=[[32, 8], [50, 12], [58, 24], [50, 36], [32, 40]],
                    highlight=[[[36, 17], [38, 18]]], midtone=[[[24, 30], [28, 34], [33, 37]], [[18, 20], [20, 28]]],
                    brush_radius=1.5)


@pytest.fixture
def opened(client, files):
    client.app.state.session.open_files(files["shaded"], files["albedo"], files["normals"])
    return client


def test_preview_runs_on_a_reduced_copy_and_every_view_renders(opened):
    session = opened.app.state.session
    session.small, session.small_scale = reduce_rgbn(session.rgbn, 32)
    r = opened.post("/api/preview", json={"sketch": lit_sketch(), "view": "residue"}, headers=H)
    assert r.status_code == 200, r.text
    data = r.json()
    assert data["scale"] == 0.5 and data["kind"] == "preview" and data["view"] == "residue"
    assert data["report"]["mode"] == "relit" and data["report"]["size"] == [32, 24]
    assert data["lighting"]["intensity"] > 0 and data["notes"] == []
    import base64

    assert decode_png(base64.b64decode(data["png"])).shape[:2] == (24, 32)
    for view in ("result", "color_warp", "warped_albedo", "warped_normals", "residue", "seam",
                 "uncovered", "grid", "jacobian"):
        r = opened.get(f"/api/view/{data['result_id']}/{view}.png", headers=H)
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        assert decode_png(r.content).shape[:2] == (24, 32)
    assert opened.get(f"/api/view/{data['result_id']}/secrets.png", headers=H).status_code == 404
    r = opened.get("/api/view/p999/result.png", headers=H)
    assert r.status_code == 404 and r.json()["error"] == "not found: p999"
    r = opened.get(f"/api/export/{data['result_id']}/result", headers=H)
    assert r.status_code == 422 and "press Apply first" in r.json()["error"]


def decode_png(data):
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def test_apply_and_export_give_the_files_the_pipeline_writes(opened, tmp_path):
    from rgbnwarp.io.result import save_result
    from rgbnwarp.warp.run import warp

    preview = opened.post("/api/preview", json={"sketch": lit_sketch()}, headers=H).json()
    r = opened.post("/api/apply", json={"sketch": lit_sketch()}, headers=H)
    assert r.status_code == 200, r.text
    rid = r.json()["result_id"]
    # the preview shows the light Apply uses (estimated once, on the full picture)
    for key in ("ambient", "direction", "intensity", "specular", "shininess"):
        np.testing.assert_allclose(preview["lighting"][key], r.json()["lighting"][key], rtol=1e-9)
    exported = decode_png(opened.get(f"/api/export/{rid}/result", headers=H).content)
    session = opened.app.state.session
    direct = save_result(warp(session.rgbn, S.loads(json.dumps(lit_sketch()))), tmp_path / "direct")
    assert np.array_equal(exported, decode_png(direct["result.png"].read_bytes()))
    r = opened.get(f"/api/export/{rid}/all", headers=H)
    assert r.headers["content-disposition"] == 'attachment; filename="rgbnwarp-result.zip"'
    import io
    import zipfile

    names = set(zipfile.ZipFile(io.BytesIO(r.content)).namelist())
    assert {"result.png", "color_warp.png", "warped_albedo.png", "warped_normals.png", "residue.png",
            "seam.png", "uncovered.png", "report.json", "sketch.json"} <= names
    assert opened.get(f"/api/export/{rid}/..%2f..%2fsession.py", headers=H).status_code == 404


def test_without_light_strokes_the_editor_warps_colours_and_says_so(opened):
    r = opened.post("/api/preview", json={"sketch": a_sketch()}, headers=H)
    assert r.status_code == 200, r.text
    assert r.json()["report"]["mode"] == "color"
    assert any("draw a midtone stroke" in n for n in r.json()["notes"])


def test_light_strokes_alone_show_the_estimate(opened):
    sk = lit_sketch()
    sk["steps"] = []
    r = opened.post("/api/preview", json={"sketch": sk}, headers=H)
    assert r.status_code == 200, r.text
    data = r.json()
    np.testing.assert_allclose(data["lighting"]["direction"], np.array([0.3, 0.4, 0.866]) / np.linalg.norm([0.3, 0.4, 0.866]), atol=0.05)
    assert any("no warping step yet" in n for n in data["notes"])


def test_new_light_direction_relights_globally(opened):
    r = opened.post("/api/preview", json={"sketch": lit_sketch(), "light_direction": [-0.6, 0.0, 0.8]}, headers=H)
    assert r.status_code == 200, r.text
    assert r.json()["report"]["mode"] == "global"
    np.testing.assert_allclose(r.json()["lighting"]["direction"], [-0.6, 0.0, 0.8], atol=1e-9)
    r = opened.post("/api/preview", json={"sketch": lit_sketch(), "light_direction": [0, 0, 0]}, headers=H)
    assert r.status_code == 422 and "not all zero" in r.json()["error"]
    r = opened.post("/api/preview", json={"sketch": a_sketch(), "light_direction": [0, 0, 1]}, headers=H)
    assert r.status_code == 422 and "draw a midtone stroke" in r.json()["error"]


def test_the_demo_folder_opens_with_its_sketch(tmp_path):
    from rgbnwarp.apps.demo import run_demo

    run_demo(tmp_path / "demo")
    found = find_inputs(tmp_path / "demo")
    assert {k: v.name for k, v in found.items()} == {
        "shaded": "input_shaded.png", "albedo": "input_albedo.png", "normals": "input_normals.png",
        "mask": "input_mask.png", "sketch": "sketch.json"}
    s = EditorSession(sketch_path=found["sketch"])
    try:
        info = s.open_files(found["shaded"], found["albedo"], found["normals"], found["mask"])
        assert info["global_relight"] is False  # the demo knows albedo and normals on the ball only
        s.load_initial_sketch()
        assert S.loads(json.dumps(s.info()["sketch"])) == S.load(found["sketch"])
    finally:
        s.close()


# -- the pictures of the views ---------------------------------------------------------------------


def test_view_pictures():
    from rgbnwarp.transport import identity_map
    from rgbnwarp.apps.server import views as V

    rng = np.random.default_rng(3)
    lin = rng.random((20, 30, 3)).astype(np.float32) ** 2
    ref = np.rint(B.linear_to_srgb(lin) * 255).astype(int)
    assert np.abs(V.srgb8(lin).astype(int) - ref).max() <= 1
    n = np.zeros((2, 2, 3), np.float32)
    n[0, 0] = [0, 0, 1]
    pic = V.normals8(n)
    assert pic[0, 0].tolist() == [128, 128, 255] and pic[1, 1].tolist() == [0, 0, 0]

    base = np.full((40, 60, 3), 100, np.uint8)
    grid = V.grid_over(base, identity_map((40, 60)), spacing=10)
    assert (grid[:, 20] == 255).all() and (grid[30, :] == 255).all()  # lines where x or y is 0 mod 10
    assert (grid[5, 5] == 50).all()                                    # the dimmed picture between them
    shifted = V.grid_over(base, identity_map((40, 60)) + [3.0, 0.0], spacing=10)
    assert (shifted[:, 17] == 255).all()                               # W(x) = x + 3 moves the lines left

    det = np.ones((40, 60))
    det[10:14, 10:14] = -0.5
    det[20:30, 30:50] = 0.5
    heat = V.det_heat(base, det)
    assert heat[11, 11].tolist() == list(V.FOLD_RGB)
    assert heat[25, 40, 2] > heat[25, 40, 0] + 50                      # stretched: blue
    assert heat[35, 5].tolist() == [int(round(0.35 * 100 + 0.65 * 255))] * 3  # det = 1: white tint


@pytest.mark.subprocess
def test_edit_on_a_busy_port_says_so():
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "rgbnwarp", "edit", "--no-browser", "--port", str(port)],
                              capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stdout == ""
    assert f"cannot listen on 127.0.0.1:{port}" in proc.stderr and "choose another --port" in proc.stderr


def test_apply_reuses_the_previews_light_estimate(opened, monkeypatch):
    """Preview and Apply of the same strokes estimate the light once (the editor's cache)."""
    from rgbnwarp import light

    calls = []
    real = light.estimate_lighting

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr("rgbnwarp.warp.run.estimate_lighting", counting)  # (where the warp binds it)
    preview = opened.post("/api/preview", json={"sketch": lit_sketch()}, headers=H).json()
    applied = opened.post("/api/apply", json={"sketch": lit_sketch()}, headers=H).json()
    assert len(calls) == 1
    assert applied["lighting"] == preview["lighting"]


# -- no normal map: estimate one ---------------------------------------------------------------


def test_estimate_normals_from_a_silhouette(client, files):
    from rgbnwarp.normals import angular_error

    session = client.app.state.session
    session.open_files(files["shaded"])  # the photo alone: colour-only
    assert not session.rgbn.has_normals
    albedo, normals, _ = sphere_rgbn()
    h, w = normals.shape[:2]
    cx, cy, r = (w - 1) / 2, (h - 1) / 2, 0.45 * min(h, w)
    t = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    outline = np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], 1).tolist()
    resp = client.post("/api/normals/estimate", json={"silhouette": outline}, headers=H)
    assert resp.status_code == 200, resp.text
    data = resp.json()
    assert data["normals_report"]["light_source"] == "auto"
    assert session.rgbn.has_normals and "estimated normals" in session.name
    inside = session.rgbn.mask & ((normals[..., 2]) > 0.3)
    assert angular_error(session.rgbn.normals, normals, inside).mean() < 8.0
    bad = client.post("/api/normals/estimate", json={"silhouette": [[1, 1], [2, 2]]}, headers=H)
    assert bad.status_code == 422 and "silhouette: needs at least 3" in bad.json()["error"]
    empty = client.post("/api/normals/estimate", json={"silhouette": [[-9, -9], [-8, -9], [-8, -8]]},
                        headers=H)
    assert empty.status_code == 422 and "mask: is empty" in empty.json()["error"]


def test_estimate_normals_from_a_painted_mask(client, files):
    """The editor's silhouette brush sends its mask as a base64 PNG (RGBA, object opaque)."""
    import base64

    session = client.app.state.session
    session.open_files(files["shaded"])
    _, normals, _ = sphere_rgbn()
    h, w = normals.shape[:2]
    yy, xx = np.mgrid[:h, :w]
    disc = (xx - (w - 1) / 2) ** 2 + (yy - (h - 1) / 2) ** 2 < (0.45 * min(h, w)) ** 2
    rgba = np.zeros((h, w, 4), np.uint8)
    rgba[disc] = (255, 220, 60, 255)  # BGRA: the page's cyan paint
    rgba[0, 0] = (255, 255, 255, 40)  # faint paint (alpha under one half) is not the object
    png = base64.b64encode(cv2.imencode(".png", rgba)[1].tobytes()).decode()
    resp = client.post("/api/normals/estimate", json={"mask_png": png}, headers=H)
    assert resp.status_code == 200, resp.text
    np.testing.assert_array_equal(session.rgbn.mask, disc)
    small = base64.b64encode(cv2.imencode(".png", rgba[:10, :10])[1].tobytes()).decode()
    for body, words in (({"mask_png": small}, f"mask_png: is 10x10 but the picture is {w}x{h}"),
                        ({"mask_png": "not base64!"}, "mask_png: is not base64"),
                        ({"mask_png": base64.b64encode(b"GIF89a").decode()}, "mask_png: is not a PNG picture"),
                        ({"mask_png": png, "silhouette": [[1, 1], [5, 1], [5, 5]]}, "not both")):
        bad = client.post("/api/normals/estimate", json=body, headers=H)
        assert bad.status_code == 422 and words in bad.json()["error"], bad.text


# -- work is never lost, what is shown is true (issue 16) -------------------------------------------


def test_each_client_keeps_its_own_results(opened):
    """Another tab's previews never push out this tab's Apply result (per-client storage)."""
    a, b = {**H, "X-RGBNWarp-Client": "tab-a"}, {**H, "X-RGBNWarp-Client": "tab-b"}
    full = opened.post("/api/apply", json={"sketch": lit_sketch()}, headers=a).json()["result_id"]
    mine = opened.post("/api/preview", json={"sketch": lit_sketch()}, headers=a).json()["result_id"]
    ids = [opened.post("/api/preview", json={"sketch": lit_sketch()}, headers=b).json()["result_id"]
           for _ in range(6)]
    assert len(set(ids + [full, mine])) == 8  # ids never collide
    for rid in (full, mine, ids[-1]):
        assert opened.get(f"/api/view/{rid}/grid.png", headers=H).status_code == 200, rid
    assert opened.get(f"/api/export/{full}/result", headers=a).status_code == 200
    # a tab keeps its newest previews (and its newest full result), not all of them
    assert opened.get(f"/api/view/{ids[0]}/result.png", headers=H).status_code == 404
    session = opened.app.state.session
    for k in range(6):  # more tabs than are remembered: the least recently active goes first
        opened.post("/api/preview", json={"sketch": lit_sketch()}, headers={**H, "X-RGBNWarp-Client": f"t{k}"})
    assert full not in session._results and len(session._clients) == 4


def test_current_work_is_kept_and_autosaved_atomically(client, session, files, tmp_path):
    session.open_files(files["shaded"], files["albedo"], files["normals"])
    unfinished = a_sketch(target=[])  # L not drawn yet: the autosave keeps it as it is
    record = {"sketch": unfinished, "state": {"steps": [{"roi": [[1, 2]]}], "active": 0}, "saved_text": "x"}
    r = client.put("/api/sketch/current", json=record, headers=H)
    assert r.status_code == 200, r.text
    path = tmp_path / "out" / "sketch.autosave.json"
    assert r.json()["autosaved"] == str(path)
    assert json.loads(path.read_text()) == unfinished
    assert sorted(p.name for p in path.parent.iterdir()) == ["sketch.autosave.json"]  # no temporary left
    info = client.get("/api/session", headers=H).json()
    assert info["current"] == record and info["autosave_path"] == str(path)
    r = client.put("/api/sketch/current", json={"sketch": "no"}, headers=H)
    assert r.status_code == 422 and "current sketch" in r.json()["error"]
    # opening other pictures starts afresh (the old work stays in its file)
    session.open_files(files["shaded"])
    assert client.get("/api/session", headers=H).json()["current"] is None


def test_autosave_beside_the_pictures_and_restored_when_newer(tmp_path, files):
    s = EditorSession()
    try:
        s.open_files(files["shaded"], files["albedo"], files["normals"])
        assert s.autosave_path == files["shaded"].parent / "sketch.autosave.json"
        s.set_current({"sketch": a_sketch()})
    finally:
        s.close()
    sk = tmp_path / "mine.json"
    sk.write_text(S.dumps(S.loads(json.dumps(a_sketch(target=[[44, 10], [60, 24], [44, 38]])))))
    auto = tmp_path / "mine.autosave.json"
    auto.write_text(json.dumps(a_sketch(target=[])))
    for newer_autosave in (False, True):
        t = time.time()
        os_times = (t - 100, t) if newer_autosave else (t, t - 100)
        import os

        os.utime(sk, (os_times[0],) * 2)
        os.utime(auto, (os_times[1],) * 2)
        s = EditorSession(sketch_path=sk)
        try:
            s.open_files(files["shaded"], files["albedo"], files["normals"])
            s.load_initial_sketch()
            s.restore_autosave()
            info = s.info()
            if newer_autosave:
                assert info["current"]["sketch"]["steps"][0]["target"] == []
                assert info["restored_from"] == str(auto)
            else:
                assert info["current"] is None and info["restored_from"] is None
        finally:
            s.close()


def test_uploads_and_the_demo_are_not_autosaved_to_disk(client, session):
    s = EditorSession()
    try:
        s.open_demo()
        assert s.autosave_path is None
        assert s.set_current({"sketch": a_sketch()})["autosaved"] is None
        assert s.info()["current"]["sketch"] == a_sketch()
    finally:
        s.close()


def test_midtone_stroke_off_the_mask_warns_and_still_warps(client, tmp_path, files):
    session = client.app.state.session
    mask = np.zeros((48, 64), np.uint8)
    cv2.circle(mask, (32, 24), 20, 255, -1)
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    session.open_files(files["shaded"], files["albedo"], files["normals"], tmp_path / "mask.png")
    sk = lit_sketch()
    sk["light"]["midtone"] = [[[1, 1], [3, 1]]]  # in the corner, off the mask
    r = client.post("/api/preview", json={"sketch": sk}, headers=H)
    assert r.status_code == 200, r.text
    data = r.json()
    assert data["report"]["mode"] == "color"
    assert any(w.startswith("light not estimated, colours warped only: midtone stroke") for w in data["report"]["warnings"])


def test_new_light_on_a_masked_picture_relights_the_known_pixels(client, tmp_path, files):
    session = client.app.state.session
    mask = np.zeros((48, 64), np.uint8)
    cv2.circle(mask, (32, 24), 20, 255, -1)
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    session.open_files(files["shaded"], files["albedo"], files["normals"], tmp_path / "mask.png")
    assert session.info()["global_relight"] is False
    sk = lit_sketch()
    plain = client.post("/api/apply", json={"sketch": sk}, headers={**H, "X-RGBNWarp-Client": "other"}).json()
    r = client.post("/api/apply", json={"sketch": sk, "light_direction": [-0.6, 0.0, 0.8]}, headers=H)
    assert r.status_code == 200, r.text
    assert r.json()["report"]["mode"] == "global" and any("inside the mask are relit" in n for n in r.json()["notes"])
    new = session.get_result(r.json()["result_id"]).warp
    old = session.get_result(plain["result_id"]).warp
    known = new.known
    # outside the known pixels nothing changes (but for the soft outline along L, whose
    # layer is relit under the new light too: within the layer's reach of L); inside: what
    # `rgbnwarp warp --light` gives
    from rgbnwarp import compose as C
    from rgbnwarp import constraints as CV
    from rgbnwarp.compose.outline import polyline_distance

    step = session.sketch_from_json(sk).steps[0]
    L = CV.build_constraints(step, known.shape).curves.target
    far = polyline_distance(L, known.shape, reach=C.REACH + 1.0)[0] > C.REACH + 0.71
    np.testing.assert_array_equal(new.result[~known & far], old.result[~known & far])
    from rgbnwarp import warp as pipeline
    expect = pipeline.warp(session.rgbn, session.sketch_from_json(sk), lighting=old.lighting,
                           light=(-0.6, 0.0, 0.8))
    np.testing.assert_array_equal(new.result, expect.result)
    np.testing.assert_allclose(new.new_lighting.direction, [-0.6, 0.0, 0.8], atol=1e-9)


def test_reversed_skeleton_is_flagged_by_name(client, tmp_path):
    from rgbnwarp.apps.server.checks import reversed_skeletons

    for name, arr in zip(("albedo", "normals", "shaded"), sphere_rgbn(96, 128)):
        np.save(tmp_path / f"{name}2.npy", arr)
    client.app.state.session.open_files(tmp_path / "shaded2.npy", tmp_path / "albedo2.npy", tmp_path / "normals2.npy")
    sk = lit_sketch()
    twice = lambda pts: (2 * np.asarray(pts, float)).tolist()  # noqa: E731 - the sketch at twice the size
    sk["steps"][0]["roi"], sk["steps"][0]["target"] = twice(sk["steps"][0]["roi"]), twice(sk["steps"][0]["target"])
    sk["light"] = {k: [twice(st) for st in v] for k, v in sk["light"].items() if k != "brush_radius"}
    src = [[80, 40], [84, 48], [88, 56]]
    sk["steps"][0]["skeletons"] = [{"source": src, "target": [[89, 56], [85, 48], [81, 40]]}]
    r = client.post("/api/preview", json={"sketch": sk}, headers=H)
    assert r.status_code == 200, r.text
    flagged = [w for w in r.json()["report"]["warnings"] if w.startswith("steps[0].skeletons[0]: the target is drawn "
                                                                         "in the opposite direction to its source")]
    assert len(flagged) == 1 and "(89.0, 56.0)" in flagged[0]
    same_way = S.Step(np.zeros((3, 2)), np.zeros((2, 2)), [S.Skeleton(src, [[81, 40], [85, 48], [89, 56]])])
    assert reversed_skeletons(same_way) == []
    # a half turn about the source's start keeps the start: not flagged
    turned = S.Step(np.zeros((3, 2)), np.zeros((2, 2)), [S.Skeleton(src, [[80, 40], [76, 32], [72, 24]])])
    assert reversed_skeletons(turned) == []


def test_figure_eight_roi_is_reported_as_crossing_itself(opened):
    sk = a_sketch(roi=[[20, 10], [44, 38], [44, 10], [20, 38]])
    r = opened.post("/api/preview", json={"sketch": sk}, headers=H)
    assert r.status_code == 422
    assert r.json()["problems"] == ["steps[0].roi: crosses itself near (32.0, 24.0); redraw the ROI as a simple loop"]


def test_det_view_has_no_hole_at_a_fixed_point():
    from rgbnwarp.apps.server.rendering import fill_holes

    m = np.zeros((20, 30), bool)
    m[4:16, 5:25] = True
    m[9:11, 14:16] = False  # a point the warp keeps in place
    m[0:3, 0:3] = True
    filled = fill_holes(m)
    assert filled[9:11, 14:16].all() and filled[4:16, 5:25].all()
    np.testing.assert_array_equal(filled[~np.pad(np.ones((12, 20), bool), ((4, 4), (5, 5)))], m[~np.pad(np.ones((12, 20), bool), ((4, 4), (5, 5)))])


def test_session_says_while_the_kernels_load(session, files):
    seen = []
    original = session.__class__.warm_up

    def watch():
        import threading

        t = threading.Thread(target=original, args=(session,))
        t.start()
        while t.is_alive():
            seen.append(session.info()["warming"])  # answered without waiting for the warm-up
            time.sleep(0.005)
        t.join()

    watch()
    assert True in seen and session.info()["warming"] is False


def test_apply_with_a_midtone_off_the_mask_warps_the_colours_and_says_why(client, tmp_path, files):
    session = client.app.state.session
    mask = np.zeros((48, 64), np.uint8)
    cv2.circle(mask, (32, 24), 20, 255, -1)
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    session.open_files(files["shaded"], files["albedo"], files["normals"], tmp_path / "mask.png")
    sk = lit_sketch()
    sk["light"]["midtone"] = [[[1, 1], [3, 1]]]
    r = client.post("/api/apply", json={"sketch": sk}, headers=H)
    assert r.status_code == 200, r.text
    assert r.json()["report"]["mode"] == "color"
    assert any(w.startswith("light not estimated") for w in r.json()["report"]["warnings"])


def test_apply_that_folds_where_the_preview_did_not_is_flagged(session):
    from types import SimpleNamespace

    from rgbnwarp.apps.demo import demo_sketch

    sk = demo_sketch()
    preview = SimpleNamespace(kind="preview", sketch=sk, warp=SimpleNamespace(report={"folded_pixels": 0}))
    session._results["p1"] = preview
    session._clients["tab"] = ["p1"]
    folding = SimpleNamespace(report={"folded_pixels": 12})
    msg = session._fold_news("tab", sk, folding)
    assert msg.startswith("the full-resolution result folds (12 pixels with det(DW) <= 0) where the preview did not")
    assert session._fold_news("tab", sk, SimpleNamespace(report={"folded_pixels": 0})) is None
    preview.warp.report["folded_pixels"] = 3  # the preview folded too: nothing new to say
    assert session._fold_news("tab", sk, folding) is None
    assert session._fold_news("other tab", sk, folding) is None  # no preview of this page


def test_a_bug_is_reported_as_one_not_as_not_found(session, files, monkeypatch):
    """A KeyError raised by a bug inside the session is a 500 that says so, not a 404."""
    session.open_files(files["shaded"], files["albedo"], files["normals"])

    def broken(*args, **kwargs):
        return {}["missing"]

    monkeypatch.setattr(session, "view_png", broken)
    with TestClient(create_app(session, TOKEN), base_url="http://127.0.0.1",
                    raise_server_exceptions=False) as c:
        r = c.get("/api/view/p1/result.png", headers=H)
    assert r.status_code == 500
    assert r.json()["error"].startswith("internal error (KeyError: 'missing'); this is a bug")
