"""CLI contract of `cellctl vision teach-drip` / `judge-drip` (issue 4)."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from controller.cli import main
from mocks.drip_scene import random_drip_scene, render_drip_scene, teach_scene, truth


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("drip")
    ts = teach_scene(angle_deg=25.0)
    cv2.imwrite(str(d / "teach.png"), render_drip_scene(ts))
    sc = random_drip_scene(np.random.default_rng(7), n_parts=4, density=0.6)
    cv2.imwrite(str(d / "scene.png"), render_drip_scene(sc))
    (d / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    return d, ts, sc


def test_teach_then_judge_json_contract(files, capsys):
    d, ts, sc = files
    p = ts.parts[0]
    rc = main(["vision", "teach-drip", str(d / "teach.png"), "--grasp", f"{p.x_px},{p.y_px}",
               "--angle", "25", "-o", str(d / "m.npz")])
    assert rc == 0 and (d / "m.npz").exists()
    capsys.readouterr()
    rc = main(["vision", "judge-drip", str(d / "m.npz"), str(d / "scene.png"),
               str(d / "broken.png"), str(d / "scene.png"), "--json"])
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert rc == 1                                   # one image failed
    assert [rec["image"] for rec in lines] == [str(d / "scene.png"), str(d / "broken.png"),
                                               str(d / "scene.png")]
    assert "error" in lines[1] and "error" not in lines[0] and "error" not in lines[2]
    rec = lines[0]
    assert isinstance(rec["ms"], float) and rec["ms"] > 0 and rec["cpu_ms"] > 0
    assert len(rec["parts"]) == len(sc.parts)
    for part in rec["parts"]:
        assert set(part) == {"x", "y", "angle_deg", "layer", "score", "overlap_score", "scrap",
                             "reason"}
        assert part["layer"] in ("upper", "lower") and isinstance(part["scrap"], bool)
        assert part["reason"] == "" and 0.0 <= part["score"] <= 1.0
    for t in truth(sc):
        q = min(rec["parts"], key=lambda r: math.hypot(r["x"] - t["x"], r["y"] - t["y"]))
        assert math.hypot(q["x"] - t["x"], q["y"] - t["y"]) < 3
        assert abs((q["angle_deg"] - t["angle_deg"] + 180) % 360 - 180) < 2
        assert q["layer"] == t["layer"]


def test_judge_with_paper_judge_and_text_output(files, capsys):
    d, ts, sc = files
    p = ts.parts[0]
    main(["vision", "teach-drip", str(d / "teach.png"), "--grasp", f"{p.x_px},{p.y_px}",
          "--angle", "25", "--roi", "700,500,1900,1450", "-o", str(d / "m2.npz")])
    capsys.readouterr()
    rc = main(["vision", "judge-drip", str(d / "m2.npz"), str(d / "scene.png"), "--judge", "paper"])
    out = capsys.readouterr().out
    assert rc == 0 and f"{len(sc.parts)} part(s)" in out


def test_teach_reports_what_it_measured_and_draws_the_template(files, capsys):
    d, ts, _ = files
    p = ts.parts[0]
    rc = main(["vision", "teach-drip", str(d / "teach.png"), "--grasp", f"{p.x_px},{p.y_px}",
               "--angle", "25", "-o", str(d / "m3.npz"), "--show", str(d / "show.png"), "--json"])
    assert rc == 0
    info = json.loads(capsys.readouterr().out)
    m = info["measured"]
    for key in ("large_length_px", "large_width_px", "small_length_px", "small_width_px",
                "size_ratio", "neck_length_px", "neck_width_px", "tube_width_px",
                "tube_length_px", "S_unit_px"):
        assert key in m
    assert m["size_ratio"] == pytest.approx(1.5, abs=0.1)
    pic = cv2.imread(str(d / "show.png"))
    assert pic is not None and 300 < pic.shape[1] < 1000 and pic.shape[2] == 3
    main(["vision", "teach-drip", str(d / "teach.png"), "--grasp", f"{p.x_px},{p.y_px}",
          "--angle", "25", "-o", str(d / "m3.npz")])
    out = capsys.readouterr().out
    assert "size ratio 1.5" in out and "S_unit" in out and "neck" in out


def test_teach_parameter_out_of_range_is_a_one_line_error(files, capsys):
    d, ts, _ = files
    p = ts.parts[0]
    rc = main(["vision", "teach-drip", str(d / "teach.png"), "--grasp", f"{p.x_px},{p.y_px}",
               "--angle", "25", "--param", "scrap_bend_deg=99", "-o", str(d / "x.npz")])
    err = capsys.readouterr().err
    assert rc == 2 and "scrap_bend_deg" in err and len(err.strip().splitlines()) == 1


def test_teach_bad_grasp_is_a_one_line_error(files, capsys):
    d, _, _ = files
    rc = main(["vision", "teach-drip", str(d / "teach.png"), "--grasp", "5,5", "--angle", "0",
               "-o", str(d / "x.npz")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("cellctl: error:") and len(err.strip().splitlines()) == 1


def test_teach_malformed_grasp_option(files, capsys):
    d, _, _ = files
    rc = main(["vision", "teach-drip", str(d / "teach.png"), "--grasp", "12", "--angle", "0",
               "-o", str(d / "x.npz")])
    assert rc == 2 and "--grasp" in capsys.readouterr().err


def test_judge_with_missing_model_is_a_one_line_error(files, capsys):
    d, _, _ = files
    rc = main(["vision", "judge-drip", str(d / "nope.npz"), str(d / "scene.png"), "--json"])
    assert rc == 2 and "cellctl: error:" in capsys.readouterr().err
