"""``--outline`` (WarpOptions.outline, the soft band beyond L) on every front end that offers
the warp options: warp, batch, animate and edit (the shared option parsing of rgbnwarp.apps.cli)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest


def _warp_argv(tmp_path):
    from rgbnwarp import io as B
    from rgbnwarp import sketch as S
    from rgbnwarp.apps.demo import demo_sketch, render_scene

    rgbn, _ = render_scene((120, 160))
    files = B.save_rgbn(rgbn, tmp_path / "in")
    S.save(demo_sketch((120, 160)), tmp_path / "sketch.json")
    return ["warp", "--albedo", str(files["albedo"]), "--normals", str(files["normals"]),
            "--shaded", str(files["shaded"]), "--mask", str(files["mask"]),
            "--sketch", str(tmp_path / "sketch.json")]


def test_cli_warp_takes_outline_and_the_report_records_it(tmp_path, capsys):
    from rgbnwarp.apps.cli import main

    base = _warp_argv(tmp_path)
    soft = {}
    for name, extra, rim in (("default", [], 2.0), ("hard", ["--outline", "0"], 0.0),
                             ("wide", ["--outline", "3.5"], 3.5)):
        out = tmp_path / name
        assert main(base + ["--out", str(out), "--float"] + extra) == 0
        report = json.loads((out / "report.json").read_text())
        assert report["outline"] == rim
        cov = np.load(out / "coverage.npy")
        soft[name] = int(((cov > 0) & (cov < 1)).sum())
    # a hard outline covers no pixel partly; a wider rim covers more of them
    assert soft["hard"] == 0 and soft["wide"] > soft["default"] > 100
    capsys.readouterr()
    for bad, words in (("20", "--outline 20.0: must be a number of pixels from 0"),
                       ("-1", "--outline -1.0: must be a number of pixels from 0"),
                       ("wide", "argument --outline: invalid float value: 'wide'")):
        target = tmp_path / f"bad{bad}"
        try:
            code = main(base + ["--out", str(target), "--outline", bad])
        except SystemExit as exc:  # (argparse's own usage error)
            code = exc.code
        assert code == 2, bad
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1, err
        assert "outline=" not in err
        assert not target.exists()


@pytest.mark.parametrize("command", ["batch", "animate", "edit"])
def test_batch_animate_and_edit_parse_outline_into_their_warp_options(command, tmp_path):
    from rgbnwarp.apps import cli, cli_options
    from rgbnwarp.compose import RIM

    parser = cli.build_parser()
    argv = {"batch": ["batch", "manifest.csv", "--out", str(tmp_path)],
            "animate": ["animate", "--shaded", "s.png", "--sketch", "k.json", "--out", "a.gif"],
            "edit": ["edit", "--no-browser"]}[command]
    read = cli_options._edit_options if command == "edit" else cli_options._warp_options
    assert read(parser.parse_args(argv + ["--outline", "0.5"])).outline == 0.5
    assert read(parser.parse_args(argv)).outline == RIM  # the library's default
    from rgbnwarp.errors import InputError

    with pytest.raises(InputError, match=r"outline=17\.0: must be a number of pixels from 0"):
        read(parser.parse_args(argv + ["--outline", "17"]))


def test_the_editor_session_warps_with_its_outline():
    with warnings.catch_warnings():  # (Starlette prefers httpx2; the client works with httpx)
        warnings.filterwarnings("ignore", message=r".*starlette\.testclient.*httpx2", category=UserWarning)
        from fastapi.testclient import TestClient

    from rgbnwarp import sketch as S
    from rgbnwarp.apps.demo import demo_sketch
    from rgbnwarp.warp.options import WarpOptions
    from rgbnwarp.warp.run import warp
    from rgbnwarp.apps.server import create_app
    from rgbnwarp.apps.server.session import EditorSession

    session = EditorSession(options=WarpOptions(outline=0.0))
    session.open_demo()
    H = {"X-RGBNWarp-Token": "t"}
    body = {"sketch": json.loads(S.dumps(demo_sketch()))}
    with TestClient(create_app(session, "t"), base_url="http://127.0.0.1") as c:
        r = c.post("/api/apply", json=body, headers=H)
        assert r.status_code == 200, r.text
        res = session._results[r.json()["result_id"]].warp
        assert res.report["outline"] == 0.0
        want = warp(session.rgbn, demo_sketch(), lighting=res.lighting, outline=0.0)
        assert np.array_equal(res.result, want.result)
        soft = warp(session.rgbn, demo_sketch(), lighting=res.lighting)
        assert not np.array_equal(res.result, soft.result)
    session.close()
