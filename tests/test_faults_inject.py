"""Issue 7 faults end to end: ``cellctl run --inject SPEC --json`` in the simulated cell.

One ``cellctl run`` subprocess (the embedded PLC emulator drives it; the UR
emulator, the world and the light run behind their real protocols) gets every
injectable fault name in its own cycle, with a clean cycle after each: the
faulted cycle must report the fault code of issue 7 (or end OK for the faults
that are survived), the PLC emulator's FAULT_RESET must clear it, and the
following cycle must run and end OK.  The drip recipe is used (fast and
deterministic in the simulated cell); the calibration and the models come
from the world's truth (:mod:`mocks.sim_commission`), so the wizard is
not part of what is tested here.

That 15-cycle run takes a minute or more: its tests are marked ``long`` (run with
CELLCTL_LONG=1); test_faults_cell.py checks each fault's code and recovery in process,
and test_run_cmd.py an injected fault through the CLI, in the default suite.  The
e-stop and the --inject parsing below are in the default suite.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mocks.sim_commission import commission_config, write_config

pytestmark = [pytest.mark.slow, pytest.mark.timeout(360)]

ROOT = Path(__file__).resolve().parents[1]
SEED = 7
#: fault name -> cycle it is injected in (a clean cycle follows each)
PLAN = {"pstop": 2, "robot-drop": 4, "plc-heartbeat": 6, "plc-drop": 8, "camera-timeout": 10,
        "camera-corrupt": 12, "calib-damage": 14}
CYCLES = 15
EXPECTED = {"pstop": ("fault", 2), "estop": ("fault", 2), "robot-drop": ("fault", 3),
            "plc-heartbeat": ("fault", 1), "plc-drop": ("ok", 0),
            "camera-timeout": ("fault", 4), "camera-corrupt": ("ok", 0),
            "calib-damage": ("fault", 5)}
SECRET = "pw-H8-never-printed-4711"


@pytest.fixture(scope="module")
def commissioned(tmp_path_factory):
    d = tmp_path_factory.mktemp("faults-inject")
    cfg_path = write_config(d / "cell.toml", d / "data", {"plc": {"password": SECRET},
                                                           "cell": {"cycle_timeout_s": 20.0}})
    commission_config(cfg_path, SEED, dp=False, drip=True)
    return cfg_path


@pytest.fixture(scope="module")
def injected_run(commissioned):
    spec = ",".join(f"{n}@cycle={c}" for n, c in PLAN.items())
    cmd = [sys.executable, "-m", "controller", "run", "--config", str(commissioned),
           "--recipe", "drip", "--cycles", str(CYCLES), "--seed", str(SEED), "--json",
           "--inject", spec]
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=str(ROOT), timeout=300)
    out = [s for s in p.stdout.splitlines() if s.strip()]
    lines = [json.loads(s) for s in out if s.startswith("{")]
    return {"proc": p, "lines": lines, "noise": [s for s in out if not s.startswith("{")], "by_cycle": {r["cycle"]: r for r in lines},
            "wall_s": time.monotonic() - t0, "config": commissioned}


@pytest.mark.long
def test_run_with_every_fault_completes_all_cycles_and_exits_1(injected_run):
    p = injected_run["proc"]
    assert p.returncode == 1, p.stderr[-3000:]     # done, but the injected cycles faulted
    assert [r["cycle"] for r in injected_run["lines"]] == list(range(1, CYCLES + 1))
    assert "injected: " in p.stderr
    for name, cycle in PLAN.items():
        assert f"{name}@cycle={cycle}" in p.stderr


@pytest.mark.long
@pytest.mark.parametrize("name", list(PLAN))
def test_injected_fault_reports_its_code_and_the_next_cycle_runs(injected_run, name):
    rows = injected_run["by_cycle"]
    cycle = PLAN[name]
    result, code = EXPECTED[name]
    row = rows.get(cycle)
    assert row is not None, f"no JSON line for cycle {cycle} ({name})"
    assert (row["result"], row["fault_code"]) == (result, code), row
    if result == "ok":
        assert row["result_code"] == 1 and row["true_pick_ok"] is True, row
    after = rows.get(cycle + 1)
    assert after is not None and after["result"] == "ok" and after["fault_code"] == 0, after


@pytest.mark.long
def test_json_stdout_holds_nothing_but_one_json_line_per_cycle(injected_run):
    assert injected_run["noise"] == []
    assert len(injected_run["lines"]) == CYCLES


@pytest.mark.long
def test_clean_cycles_between_faults_pick_the_true_upper_part(injected_run):
    faulted = {c for n, c in PLAN.items() if EXPECTED[n][0] == "fault"}
    clean = [r for r in injected_run["lines"] if r["cycle"] not in faulted]
    assert clean and all(r["result"] == "ok" and r["true_pick_ok"] for r in clean), clean


@pytest.mark.long
def test_cycle_log_holds_every_cycle_with_its_fault_code(injected_run):
    from controller.config import load_config, resolve_path
    cfg = load_config(injected_run["config"])
    db = resolve_path(cfg, cfg["cell"]["log_db"])
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        cols = [c[1] for c in con.execute("PRAGMA table_info(cycles)")]
        rows = con.execute("SELECT * FROM cycles ORDER BY id").fetchall()
    finally:
        con.close()
    recs = [dict(zip(cols, r)) for r in rows]
    last = recs[-CYCLES:]
    assert len(last) == CYCLES
    seqs = {r["seq"]: r for r in last}
    for line in injected_run["lines"]:
        rec = seqs.get(line["seq"])
        assert rec is not None, f"cycle seq {line['seq']} not in the log"
        assert rec["fault_code"] == line["fault_code"]
        assert rec["status"] == line["result"]


@pytest.mark.long
def test_run_output_and_log_never_show_the_plc_password(injected_run):
    p = injected_run["proc"]
    assert SECRET not in p.stdout and SECRET not in p.stderr
    data = Path(injected_run["config"]).parent / "data"
    for f in data.rglob("*"):
        if f.is_file() and f.suffix in (".sqlite", ".json", ".log", ".txt", ".csv"):
            assert SECRET.encode() not in f.read_bytes(), f


def test_estop_is_fault_2_and_after_release_the_next_cycle_runs(commissioned):
    from controller.cell.inject import InjectionPlan, parse_spec
    from controller.cell.runner import CellRun
    from controller.config import load_config
    from mocks.sim_cell import SimCell
    plan = InjectionPlan(parse_spec("estop@cycle=2"), seed=SEED)
    recs = []
    cfg = load_config(commissioned)
    with SimCell(cfg, seed=SEED, plc_requests=CellRun.plc_requests("drip", 3)) as sim, \
            CellRun(cfg, sim=sim, cycles=3, inject=plan) as run:
        deadline = time.monotonic() + 20.0
        while len(recs) < 3 and time.monotonic() < deadline:
            r = run.next_record(0.5)
            if r is not None:
                recs.append(r)
    assert [(r.result, r.fault_code) for r in recs[:2]] == [("ok", 0), ("fault", 2)]
    assert len(recs) == 3 and recs[2].result == "ok", [(r.cycle, r.result) for r in recs]


@pytest.mark.parametrize("spec, what", [("bogus@cycle=1", "NAME one of"),
                                        ("pstop@cycle=0", "integer >= 1"),
                                        ("pstop@p=1.5", "probability"),
                                        ("pstop", "NAME@cycle=N")])
def test_bad_inject_spec_is_a_one_line_error_before_anything_starts(capsys, spec, what):
    from controller.cli import main
    rc = main(["run", "--cycles", "1", "--inject", spec])
    err = capsys.readouterr().err
    assert rc == 2 and what in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
