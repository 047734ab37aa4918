"""benchmarks/selection_flow.py: the counts of successful agents kept, gained and lost between selections."""

from __future__ import annotations

import importlib.util
import json

import pytest
from helpers import ROOT

_spec = importlib.util.spec_from_file_location("selection_flow", ROOT / "benchmarks" / "selection_flow.py")
selection_flow = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(selection_flow)


def event(iteration: int, kept: list[int], returns: list[float]) -> dict:
    mutated = [i for i in range(len(returns)) if i not in kept]
    return {"iteration": iteration, "kept": kept, "mutated": mutated, "returns": returns}


def test_counts_on_a_hand_made_history(tmp_path, capsys):
    # agents 0..3; S = successful (> -70)
    events = [
        event(50, [0, 1], [-30.0, -140.0, -30.0, -140.0]),  # 2 S shown, 1 kept (agent 0)
        event(100, [0, 2], [-140.0, -40.0, -35.0, -50.0]),  # kept S 0 lost, kept 1 gained, fresh 2 and 3 S
        event(150, [1, 2], [-140.0, -30.0, -145.0, -35.0]),  # kept 0 at the wall, kept S 2 lost, fresh 1, 3 S
    ]
    run = tmp_path / "run"
    run.mkdir()
    (run / "selections.json").write_text(json.dumps(events[::-1]))  # order restored by iteration
    result = selection_flow.main([str(run), "--out", str(tmp_path / "flow.json")])
    flow = result[str(run)]
    assert flow == {
        "selections": 3,
        "successful_shown": 2 + 3 + 2,
        "successful_kept": 1 + 1 + 1,
        "fresh": 4,
        "fresh_became_successful": 4,
        "kept_unsuccessful": 2,
        "kept_unsuccessful_became_successful": 1,
        "kept_successful": 2,
        "kept_successful_lost": 2,
    }
    assert result["total"] == flow
    assert json.loads((tmp_path / "flow.json").read_text())["total"] == flow
    assert "kept_successful_lost" in capsys.readouterr().out


def test_threshold_moves_what_counts_as_success():
    events = [event(50, [0], [-50.0, -80.0]), event(100, [0], [-50.0, -80.0])]
    assert selection_flow.selection_flow(events, -70)["successful_shown"] == 2
    assert selection_flow.selection_flow(events, -90)["successful_shown"] == 4


def test_a_directory_without_selections_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no selections\.json"):
        selection_flow.main([str(tmp_path)])
