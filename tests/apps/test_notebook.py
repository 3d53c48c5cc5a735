"""The editor in a notebook (rgbnwarp.apps.notebook.Editor), without a browser: its server, the page's
sketch channel (PUT/GET /api/sketch/current), framing rules, closing. The browser round trip is in
apps/test_notebook_browser.py."""

from __future__ import annotations

import json
import urllib.error
import urllib.request

import numpy as np
import pytest

from rgbnwarp import sketch as S
from rgbnwarp.apps.demo import demo_sketch, render_scene
from rgbnwarp.errors import InputError, SketchError
from rgbnwarp.apps.notebook import LOCAL_FRAME_ANCESTORS, Editor


@pytest.fixture(scope="module")
def rgbn():
    return render_scene()[0]


def call(ed, path, method="GET", body=None, token=True):
    headers = {"Content-Type": "application/json"}
    if token:
        headers["X-RGBNWarp-Token"] = ed._app.state.token
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(ed._base + path, data=data, method=method, headers=headers)
    with urllib.request.urlopen(req, timeout=30) as answer:
        return answer.status, dict(answer.headers), answer.read()


def put_sketch(ed, sketch_obj, seq):
    return call(ed, "/api/sketch/current", "PUT", {"seq": seq, "sketch": sketch_obj})


def test_editor_gives_back_the_page_sketch(rgbn):
    with Editor(rgbn) as ed:
        assert ed.sketch == S.Sketch()  # nothing drawn yet
        want = demo_sketch()
        put_sketch(ed, json.loads(S.dumps(want)), 1)
        got = ed.sketch
        assert isinstance(got, S.Sketch) and got == want
        # an older change arriving late does not win
        put_sketch(ed, {"format": "rgbnwarp.sketch", "version": 1, "steps": []}, 0)
        assert ed.sketch == want
        # an emptied page (everything undone) gives an empty sketch
        put_sketch(ed, {"format": "rgbnwarp.sketch", "version": 1, "steps": []}, 2)
        assert ed.sketch == S.Sketch()
    assert ed.closed


def test_editor_opens_with_a_sketch_and_keeps_the_last_one_after_close(rgbn, tmp_path):
    path = tmp_path / "s.json"
    S.save(demo_sketch(), path)
    ed = Editor(rgbn, path)
    try:
        status, _, body = call(ed, "/api/session")
        info = json.loads(body)
        assert info["sketch"] == json.loads(S.dumps(demo_sketch()))  # what the page opens with
        assert info["width"] == 320 and info["height"] == 240
        assert ed.sketch == demo_sketch()
    finally:
        ed.close()
    ed.close()  # idempotent
    assert ed.sketch == demo_sketch()
    with pytest.raises(urllib.error.URLError):
        call(ed, "/api/session")
    assert "closed" in ed._repr_html_() and repr(ed) == "Editor(closed)"


def test_incomplete_drawing_is_a_sketch_error(rgbn):
    with Editor(rgbn) as ed:
        roi_only = {"format": "rgbnwarp.sketch", "version": 1,
                    "steps": [{"roi": [[10, 10], [60, 10], [60, 60]], "target": []}]}
        put_sketch(ed, roi_only, 1)
        with pytest.raises(SketchError, match="the editor's sketch") as info:
            ed.sketch
        assert any("target" in p for p in info.value.problems)


def test_sketch_channel_needs_the_token_and_an_object(rgbn):
    with Editor(rgbn) as ed:
        with pytest.raises(urllib.error.HTTPError) as info:
            call(ed, "/api/sketch/current", token=False)
        assert info.value.code == 401
        with pytest.raises(urllib.error.HTTPError) as info:
            put_sketch(ed, [1, 2], 1)
        assert info.value.code == 422
        with pytest.raises(urllib.error.HTTPError) as info:
            put_sketch(ed, {"steps": []}, "one")
        assert info.value.code == 422 and b"seq must be an integer" in info.value.read()


def test_the_page_may_be_framed_by_local_notebooks_only(rgbn):
    from rgbnwarp.apps.server import EditorSession, create_app

    with Editor(rgbn) as ed:
        _, headers, page = call(ed, "/", token=False)
        assert f"frame-ancestors {LOCAL_FRAME_ANCESTORS}" in headers["content-security-policy"]
        html = ed._repr_html_()
        assert "<iframe" in html and ed.url in html and 'height="760"' in html
    # `rgbnwarp edit` itself keeps refusing frames
    session = EditorSession()
    try:
        index = next(r.endpoint for r in create_app(session).routes if getattr(r, "path", "") == "/")
        assert "frame-ancestors 'none'" in index().headers["content-security-policy"]
    finally:
        session.close()
    session = EditorSession()
    try:
        with pytest.raises(InputError, match="frame_ancestors must be CSP sources"):
            create_app(session, frame_ancestors="'self'; script-src *")
        with pytest.raises(InputError, match="frame_ancestors must be CSP sources"):
            Editor(rgbn, frame_ancestors="*\r\nX-Injected: 1")
    finally:
        session.close()


def test_bad_arguments_are_clear_errors(rgbn):
    with pytest.raises(InputError, match=r"port must be a port number \(0 to 65535"):
        Editor(rgbn, port=70000)
    with pytest.raises(InputError, match="height must be a whole number of pixels, at least 200"):
        Editor(rgbn, height=50)
    with pytest.raises(InputError, match="rgbn must be an RGBNImage"):
        Editor(np.zeros((4, 4)))
    far = S.Sketch(steps=[S.Step(roi=[[0, 0], [5000, 0], [5000, 10]], target=[[5000, 0], [5000, 10]])])
    with pytest.raises(SketchError, match="outside"):
        Editor(rgbn, far)
    with Editor(rgbn) as ed:
        port = ed._sock.getsockname()[1]
        with pytest.raises(InputError, match=f"port {port}: cannot listen on 127.0.0.1"):
            Editor(rgbn, port=port)


@pytest.mark.subprocess
def test_editor_is_stopped_at_interpreter_exit(tmp_path):
    import subprocess
    import sys

    code = ("from rgbnwarp.apps.demo import render_scene\n"
            "from rgbnwarp.apps.notebook import Editor\n"
            "ed = Editor(render_scene((48, 64))[0])\n"
            "print(ed.session._workdir, flush=True)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    from pathlib import Path

    workdir = Path(out.stdout.strip().splitlines()[-1])
    assert workdir.name.startswith("rgbnwarp-edit-") and not workdir.exists()


def test_reachable_from_the_package():
    import subprocess
    import sys

    code = "import rgbnwarp; print(rgbnwarp.notebook.Editor.__name__, rgbnwarp.display.MAX_SIDE)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.split() == ["Editor", "1024"], out.stderr


def test_close_all_closes_the_editors_left_open(rgbn):
    Editor.close_all()
    first, second = Editor(rgbn), Editor(rgbn)
    assert Editor.close_all() == 2
    assert first.closed and second.closed and Editor.close_all() == 0
    for ed in (first, second):
        with pytest.raises(urllib.error.URLError):
            call(ed, "/api/session")
