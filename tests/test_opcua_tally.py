"""What the OPC UA server publishes, from the observer calls alone (no server, own clocks):
the PackML state nesting, the time spent per mode and state, the alarm's life, the
speeds, and the accumulated counts taken from the cycle log."""

from __future__ import annotations

import pytest

from controller.cell.observer import CycleReport
from controller.opcua.model import state_path
from controller.opcua.tally import CellTally, counts_from_log


class Clock:
    def __init__(self):
        self.t = 1000.0

    def __call__(self):
        return self.t


def tally(**kw):
    clock = Clock()
    return CellTally({"dp": 1, "drip": 2}, clock=clock, wall=lambda: clock.t + 1.7e9,
                     **kw), clock


@pytest.mark.parametrize("state, path", [
    ("Execute", ("Cleared", "Running", "Execute")), ("Resetting", ("Cleared", "Running", "Resetting")),
    ("Stopped", ("Cleared", "Stopped", "")), ("Clearing", ("Cleared", "Clearing", "")),
    ("Aborting", ("Aborting", "", "")), ("Aborted", ("Aborted", "", ""))])
def test_each_cell_state_sits_in_the_packml_machine_opc_30050_puts_it_in(state, path):
    assert state_path(state) == path


def test_time_is_kept_per_mode_and_state_and_the_current_entry_restarts_on_change():
    t, clock = tally()
    t.on_mode("AUTO")                       # mode 1 (Produce) from t = 1000
    t.on_state("Idle", 4)
    clock.t += 7.0
    t.on_state("Execute", 6)
    clock.t += 3.0
    s = t.snapshot()
    assert s["mode"] == 1 and s["mode_current_s"][1] == pytest.approx(10.0)
    assert s["state_cumulative_s"][1][4] == pytest.approx(7.0)
    assert s["state_cumulative_s"][1][6] == pytest.approx(3.0)
    assert s["state_current_s"][1][6] == pytest.approx(3.0) and s["state_current_s"][1][4] == 0
    t.on_mode("MAINTENANCE")
    clock.t += 2.0
    s = t.snapshot()
    assert s["mode_cumulative_s"][1:3] == pytest.approx([10.0, 2.0])
    assert s["state_cumulative_s"][2][6] == pytest.approx(2.0)    # Execute, in Maintenance
    assert s["since_reset_s"] == pytest.approx(12.0)


def test_a_fault_is_active_until_the_cell_leaves_clearing_and_stays_in_the_history():
    t, clock = tally()
    t.on_state("Execute", 6)
    t.on_fault(5, "calibration file damaged")
    t.on_state("Aborting", 8)
    t.on_state("Aborted", 9)
    s = t.snapshot()
    assert [a["code"] for a in s["alarms_active"]] == [5]
    assert s["stop_reason"]["code"] == 5 and s["alarms_active"][0]["acked_at"] is None
    clock.t += 1.0
    t.on_state("Clearing", 1)
    assert t.snapshot()["alarms_active"][0]["acked_at"] == pytest.approx(clock.t + 1.7e9)
    t.on_state("Aborted", 9)                # the cause was still there: still active
    assert len(t.snapshot()["alarms_active"]) == 1
    t.on_state("Clearing", 1)
    t.on_state("Stopped", 2)
    s = t.snapshot()
    assert s["alarms_active"] == []
    assert [(a["code"], a["text"]) for a in s["alarm_history"]] == \
        [(5, "calibration missing or invalid")]
    assert s["alarm_history"][0]["cleared_at"] is not None


def test_counts_per_recipe_speeds_and_the_accumulated_counts_of_the_log():
    t, clock = tally(acc_base={"drip": {"ok": 40, "ng": 2, "fault": 1}})
    for i, (result, cycle_s) in enumerate([("ok", 10.0), ("ng", 5.0), ("ok", 20.0),
                                           ("fault", 1.0), ("ok", 30.0)]):
        clock.t += 12.0
        t.on_cycle_finished(CycleReport(cycle=i + 1, seq=i + 1, recipe="drip",
                                        product="default", result=result, cycle_s=cycle_s))
    s = t.snapshot()
    assert s["counts"]["drip"] == {"ok": 3, "ng": 1, "fault": 1}
    assert s["acc"]["drip"] == {"ok": 43, "ng": 3, "fault": 2}
    assert s["counts"]["dp"] == {"ok": 0, "ng": 0, "fault": 0}
    assert s["mach_speed"] == pytest.approx(60.0 / 20.0)      # median OK cycle 20 s
    assert s["cur_mach_speed"] == pytest.approx(4.0)          # 4 processed in the last 60 s
    clock.t += 61.0
    assert t.snapshot()["cur_mach_speed"] == 0.0
    assert s["last_result"]["result"] == "ok" and s["last_result"]["cycle"] == 5


def test_counts_from_the_cycle_log_group_its_rows_by_recipe_and_status(tmp_path):
    from controller.cyclelog import CycleLog
    log = CycleLog(tmp_path / "cycles.sqlite")
    for recipe, status in [("dp", "ok"), ("dp", "ok"), ("dp", "ng"), ("drip", "fault")]:
        log.finish_cycle(log.start_cycle(recipe=recipe, product="1", seq=1), status=status)
    log.start_cycle(recipe="dp", product="1", seq=2)      # running: not counted
    log.close()
    got = counts_from_log(tmp_path / "cycles.sqlite")
    assert got == {"dp": {"ok": 2, "ng": 1, "fault": 0}, "drip": {"ok": 0, "ng": 0, "fault": 1}}
    assert counts_from_log(tmp_path / "absent.sqlite") == {}
