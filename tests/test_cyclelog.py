"""The cycle log: WAL, one record per transaction, interrupted marker, image budget, CLI."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from controller.cli import main
from controller.cyclelog import CycleLog

ROOT = Path(__file__).resolve().parents[1]


def _one_cycle(log: CycleLog, seq: int, status: str = "ok") -> int:
    cid = log.start_cycle(recipe="dp", product="1", seq=seq, cycle_index=seq)
    log.add_step(cid, "locate_target", 1.0, 1.2)
    log.add_detection(cid, "locate_target", 0, "dp1", 812.25, 604.5, 0.125, 0.93, 85.1, -402.2)
    log.add_detection(cid, "locate_target", 0, "dp2", 1701.0, 1203.0, -0.25, 0.91, 1515.0, 402.4)
    log.add_iteration(cid, 0, 3.21, 1.9, 1.0, -2.0, 1.9)
    log.add_iteration(cid, 1, 0.031, 0.002)
    log.finish_cycle(cid, status=status, result_code=1 if status == "ok" else 102,
                     cycle_s=12.5, iterations=1, residual_mm=0.031, residual_deg=0.002)
    return cid


def test_log_is_wal_and_holds_steps_detections_iterations(tmp_path):
    log = CycleLog(tmp_path / "c.sqlite")
    cid = _one_cycle(log, 5)
    mode = sqlite3.connect(tmp_path / "c.sqlite").execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"
    c = log.cycles()[-1]
    assert (c["seq"], c["status"], c["result_code"], c["iterations"]) == (5, "ok", 1, 1)
    d = log.details(cid)
    assert [s["name"] for s in d["steps"]] == ["locate_target"]
    assert {x["camera"] for x in d["detections"]} == {"dp1", "dp2"}
    assert [round(i["residual_mm"], 3) for i in d["iterations"]] == [3.21, 0.031]
    log.close()


def test_killed_process_leaves_running_row_marked_interrupted_on_restart(tmp_path):
    db = tmp_path / "c.sqlite"
    code = textwrap.dedent(f"""
        import os, signal
        from controller.cyclelog import CycleLog
        log = CycleLog({str(db)!r})
        cid = log.start_cycle(recipe="dp", product="1", seq=1)
        log.finish_cycle(cid, status="ok", result_code=1)
        cid = log.start_cycle(recipe="dp", product="1", seq=2)
        log.add_step(cid, "pick", 1.0, 2.0)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == -9
    log = CycleLog(db)
    assert log.interrupted_on_open == 1
    rows = log.cycles()
    assert [(c["seq"], c["status"]) for c in rows] == [(1, "ok"), (2, "interrupted")]
    assert log.details(rows[1]["id"])["steps"][0]["name"] == "pick"    # committed, not lost
    log.close()


def test_images_of_ng_cycles_stay_under_the_budget_oldest_deleted_first(tmp_path):
    rng = np.random.default_rng(7)
    log = CycleLog(tmp_path / "c.sqlite", image_budget_mb=0.5)
    ids = []
    for seq in range(6):
        cid = _one_cycle(log, seq, "ng")
        ids.append(cid)
        img = rng.integers(0, 256, size=(400, 400), dtype=np.uint8)     # ~160 kB as PNG
        log.save_images(cid, {"dp1": img})
    files = sorted((tmp_path / "images").glob("*.png"))
    total = sum(f.stat().st_size for f in files)
    assert total <= 0.5 * 1024 * 1024
    assert 1 <= len(files) < 6
    kept = {int(f.name[5:12]) for f in files}
    assert max(ids) in kept and min(ids) not in kept                  # newest kept, oldest gone
    log.close()


def test_async_image_writer_and_export_json_csv(tmp_path, capsys):
    db = tmp_path / "c.sqlite"
    log = CycleLog(db)
    cid = _one_cycle(log, 1, "ng")
    _one_cycle(log, 2)
    log.save_images_async(cid, {"dp2": np.zeros((20, 30, 3), np.uint8)})
    log.flush_images()
    assert log.details(cid)["images"][0]["camera"] == "dp2"
    log.close()
    assert main(["log", "--db", str(db), "export", "--json"]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["seq"] for x in lines] == [1, 2] and lines[0]["iterations"][0]["n"] == 0
    out = tmp_path / "c.csv"
    assert main(["log", "--db", str(db), "export", "--csv", "-o", str(out)]) == 0
    rows = out.read_text().splitlines()
    assert rows[0].startswith("id,cycle_index,recipe") and len(rows) == 3
    assert main(["log", "--db", str(db), "tail", "-n", "1"]) == 0
    tail = capsys.readouterr().out
    assert "seq 2" in tail and "seq 1 " not in tail


def test_log_cli_names_a_missing_database(tmp_path, capsys):
    assert main(["log", "--db", str(tmp_path / "none.sqlite"), "tail"]) == 2
    assert "none.sqlite" in capsys.readouterr().err
