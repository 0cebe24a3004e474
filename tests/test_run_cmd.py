"""`cellctl run`: the --json contract, summary, exit code, --plc following another PLC,
--inject parsing.  Runs the real command on a simulated cell commissioned from its
truth (tests/cell_sim_support.py), so the wizard is not under test here."""

from __future__ import annotations

import json

import pytest

from mocks.sim_commission import commission_dp
from controller.cell.inject import InjectionPlan, parse_spec
from controller.cli import main
from controller.config import default_config_text, load_config
from cellctl.errors import ConfigError
from mocks.plc_emulator import EmulatorPolicy, PlcEmulator
from mocks.sim_cell import SimCell
from sim_speed import ROBOT_URL

pytestmark = pytest.mark.slow

CONTRACT = {"cycle": int, "seq": int, "recipe": str, "result": str, "result_code": int,
            "fault_code": int, "iterations": int, "residual_mm": float, "residual_deg": float,
            "cycle_s": float, "vision_ms": float}


@pytest.fixture(scope="module")
def config_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("runcmd")
    text = default_config_text().replace('data_dir = "var"', f'data_dir = "{d}"')
    text = text.replace('calibration = "calibration_86.json"', 'calibration = ""')
    text = text.replace('url = "sim://ur"', f'url = "{ROBOT_URL}"', 1)   # moves 4x faster
    text = text.replace("speed_mm_s = 250\napproach_speed_mm_s = 50\naccel_mm_s2 = 1200\n"
                        "vacuum_settle_s = 0.2",
                        "speed_mm_s = 1500\napproach_speed_mm_s = 500\naccel_mm_s2 = 8000\n"
                        "vacuum_settle_s = 0.05")
    path = d / "cell.toml"
    path.write_text(text)
    cfg = load_config(path)
    with SimCell(cfg, seed=7, with_plc=False) as sim:
        commission_dp(sim, sim.cfg)
    return path


def _lines(out: str) -> list[dict]:
    return [json.loads(x) for x in out.splitlines() if x.startswith("{")]


def test_json_lines_follow_the_contract_and_exit_code_is_0(config_file, capsys):
    rc = main(["run", "--config", str(config_file), "--cycles", "2", "--json", "--recipe", "dp"])
    cap = capsys.readouterr()
    lines = _lines(cap.out)
    assert rc == 0, cap.err[-2000:]
    assert [x["cycle"] for x in lines] == [1, 2]
    assert "operator screen: http://127.0.0.1:" in cap.err      # the default [hmi]
    for x in lines:
        assert set(x) == set(CONTRACT) | {"true_residual_mm"}
        for k, typ in CONTRACT.items():
            assert isinstance(x[k], typ), (k, x[k])
        assert x["recipe"] == "dp" and x["result"] in ("ok", "ng", "fault")
        assert x["seq"] >= 1 and x["cycle_s"] > 0
        if x["result"] == "ok":
            assert x["result_code"] == 1 and x["true_residual_mm"] is not None
            assert x["true_residual_mm"] <= 0.1
        elif x["result"] == "ng":
            assert x["result_code"] in (100, 101, 102) and x["true_residual_mm"] is None
    assert "summary: 2 cycles:" in cap.err and "DP true residual" in cap.err  # on stderr
    assert cap.err.startswith("log: ") and (config_file.parent / "log" / "cellctl.log").exists()


def test_with_another_plc_the_cell_follows_it_and_starts_no_emulator(config_file, capsys):
    emu = PlcEmulator(EmulatorPolicy(recipes=(1,), cycles=1, products=(7,)), port=0).start()
    try:
        rc = main(["run", "--config", str(config_file), "--cycles", "1", "--json",
                   "--plc", emu.url])
        cap = capsys.readouterr()
        lines = _lines(cap.out)
        rec = emu.wait_cycles(1, 5.0)[0]
    finally:
        emu.stop()
    # product 7 is unknown: a handshake violation the external PLC sees as fault 8,
    # reset by its own policy, so the run ends without an uncleared fault
    assert lines[0]["result"] == "fault" and lines[0]["fault_code"] == 8
    assert rec.outcome == "fault" and rec.fault_code == 8 and rec.seq == lines[0]["seq"]
    assert rc == 1, cap.err[-1500:]      # done, but a cycle faulted


def test_text_mode_prints_a_status_line_per_cycle_and_the_summary(config_file, capsys):
    import socket
    import threading
    with socket.socket() as s:          # and --opcua: the server runs beside the cell
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = main(["run", "--config", str(config_file), "--cycles", "1", "--inject",
               "calib-damage@cycle=1", "--opcua", f"opc.tcp://127.0.0.1:{port}"])
    cap = capsys.readouterr()
    out = cap.out
    assert f"OPC UA server opc.tcp://127.0.0.1:{port}: no security (loopback); " \
        "anonymous read-only" in cap.err
    assert not any(t.name == "opcua-server" for t in threading.enumerate())   # stopped
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))     # and its port closed
    assert "cycle 1 (seq 1) dp FAULT fault 5: calibration file" in out
    assert "summary: 1 cycle: 0 OK, 0 NG" in out and "1 faulted" in out
    assert "injected: calib-damage@cycle=1" in out
    assert "true residual" not in out and "drip" not in out    # nothing that did not apply
    assert "FAULT 5" not in cap.err          # the cycle line said it: not a second time
    assert rc == 1          # reset by the emulated PLC, but the cycle faulted


def test_inject_spec_is_parsed_or_refused_with_the_item_named():
    plan = InjectionPlan(parse_spec("pstop@cycle=3,plc-drop@p=0.5"), seed=7)
    assert [i.name for i in plan.items] == ["pstop", "plc-drop"]
    assert "pstop" in plan.due(3) and "pstop" not in plan.due(2)
    hits = sum("plc-drop" in plan.due(n) for n in range(1, 401))
    assert 150 < hits < 250
    for bad in ("pstop", "boom@cycle=1", "pstop@cycle=0", "estop@p=2", "estop@when=1"):
        with pytest.raises(ConfigError, match="--inject"):
            parse_spec(bad)


def test_a_product_not_taught_is_reported_once_and_a_cycle_of_it_is_ng_with_the_reason(
        config_file, capsys):
    rc = main(["run", "--config", str(config_file), "--cycles", "1", "--recipe", "dp",
               "--product", "2"])
    cap = capsys.readouterr()
    reason = "not taught: product 2 (86-inch) (teach with `cellctl calibrate --product 2`)"
    assert cap.err.count(reason) == 1 and "warning" not in cap.err      # once, no warning
    assert f"cycle 1 (seq 1) dp NG 100: {reason}" in cap.out           # nothing moved: NG
    assert rc == 0                                                      # an NG is a result


def test_on_a_terminal_the_run_shows_the_cycle_in_progress_and_an_explained_summary(
        config_file, tmp_path):
    import os
    import sys
    from pathlib import Path

    from term_screen import BAR, TIMESTAMP, run_in_pty, screen_lines
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]), TERM="xterm")
    rc, raw = run_in_pty([sys.executable, "-m", "controller", "run", "--config",
                          str(config_file), "--cycles", "1", "--recipe", "dp"],
                         cwd=tmp_path, env=env, timeout_s=240)
    assert rc == 0, raw
    shown = screen_lines(raw)
    assert shown[0] == f"log: {config_file.parent / 'log' / 'cellctl.log'}"
    assert shown.count("not taught: product 2 (86-inch) (teach with `cellctl calibrate "
                       "--product 2`)") == 1
    # the live line showed the cycle in progress (state / step, seconds) and is gone
    assert "cycle 1 dp product 1: Execute / " in raw and " s\x1b[K" in raw
    assert not any(s.startswith("cycle 1 dp product") for s in shown)
    cycle = [s for s in shown if s.startswith("cycle 1 (seq 1) dp ")]
    assert len(cycle) == 1 and " s, vision " in cycle[0]
    summary = shown[shown.index(next(s for s in shown if s.startswith("summary: 1 cycle"))):]
    assert summary[1].startswith("  cycle time, PLC request to DONE: median ")
    assert "drip" not in " ".join(summary) and " - " not in " ".join(summary)
    for s in shown:
        assert not TIMESTAMP.match(s) and not BAR.search(s) and "Warning" not in s, s
