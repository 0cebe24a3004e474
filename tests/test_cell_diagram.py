"""The state diagram is generated from the machines and docs/STATE_MACHINE.md matches it."""

from pathlib import Path

from controller.cell.diagram import mermaid, state_machine_markdown
from controller.cell.machine import STATE_NUMBERS, TRANSITIONS
from controller.cli import main
from controller.plc_map import PackMLState

ROOT = Path(__file__).resolve().parents[1]


def test_docs_state_machine_matches_the_generated_diagram():
    assert (ROOT / "docs" / "STATE_MACHINE.md").read_text("utf-8") == state_machine_markdown()


def test_diagram_has_every_state_transition_and_recipe_step(capsys):
    assert main(["diagram"]) == 0
    out = capsys.readouterr().out
    assert out == mermaid() and out.startswith("stateDiagram-v2")
    for name, number in STATE_NUMBERS.items():
        assert f'state "{name} ({number})" as {name}' in out
        assert PackMLState[name.upper()] == number
    for t in TRANSITIONS:
        if t["trigger"] != "abort":
            srcs = t["source"] if isinstance(t["source"], list) else [t["source"]]
            for s in srcs:
                assert f"{s} --> {t['dest']}:" in out
    for step in ("dp_locate_target", "dp_align", "dp_return_part", "drip_judge"):
        assert f"as {step}" in out
    assert "dp_locate_plate --> dp_align: correct" in out
