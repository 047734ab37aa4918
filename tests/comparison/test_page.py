"""torchrl_htse.comparison's pages: what is significant in words, a task's section and the front-page table."""

from __future__ import annotations

import json

from torchrl_htse.comparison import comparison_section, front_page_table, significance_sentences


def _test(metric: str, baseline: str, p: float, difference: float = 0.4) -> dict:
    return {
        "metric": metric,
        "baseline": baseline,
        "htse": 0.6,
        "other": 0.6 - difference,
        "difference": difference,
        "p_value": p,
        "significant": p < 0.05,
        "seeds": [5, 4],
    }


def test_one_sentence_per_baseline_says_what_is_significant_and_what_is_not():
    tests = [
        _test("success_rate", "DvD-PPO", 0.5),
        _test("qd_score", "DvD-PPO", 0.4),
        _test("success_rate", "QD-PPO", 0.008),
        _test("routes_successful", "QD-PPO", 0.01, difference=-1.0),
    ]
    dvd, qd = significance_sentences(tests)
    assert dvd.startswith("- against DvD-PPO (5 and 4 seeds): not significant: success rate (0.6 vs 0.2")
    assert dvd.endswith("QD-score (0.6 vs 0.2, p = 0.400)") and "; " not in dvd, "nothing significant"
    assert qd == (
        "- against QD-PPO (5 and 4 seeds): significant: success rate higher (0.6 vs 0.2, p = 0.008), "
        "route classes among successful agents lower (0.6 vs 1.6, p = 0.010)"
    )
    assert significance_sentences([]) == []


def _record(tmp_path):
    folder = tmp_path / "compare_point"
    folder.mkdir()
    row = {"method": "HTSE", "seeds": [0, 1, 2], "success_rate": {"mean": 0.6, "low": 0.5, "high": 0.7}}
    other = {"method": "QD-PPO", "seeds": [0, 1], "success_rate": {"mean": 0.2, "low": 0.1, "high": 0.3}}
    record = {
        "commit": "abc1234",
        "command": "python benchmarks/compare.py --env point",
        "results": [row, other],
        "tests": [_test("success_rate", "QD-PPO", 0.03)],
    }
    (folder / "compare.json").write_text(json.dumps(record))
    (folder / "table.md").write_text("| method |\n|---|\n| HTSE |\n\n")
    (folder / "median_agent_curve.png").write_bytes(b"png")
    return folder, record


def test_a_tasks_section_has_the_runs_words_table_and_figures_from_its_files(tmp_path):
    folder, _ = _record(tmp_path)
    section = comparison_section(folder, "point", relative_to=tmp_path)
    assert section.startswith("## POINT\n\nRuns at commit `abc1234`, HTSE: 3 seeds, QD-PPO: 2 seeds; ")
    assert "made by `python benchmarks/compare.py --env point` (run folders" in section
    assert "[`compare_point/runs/`](compare_point/runs)" in section
    assert "- against QD-PPO (5 and 4 seeds): significant: success rate higher" in section
    assert "| method |\n|---|\n| HTSE |\n" in section
    assert "](compare_point/median_agent_curve.png)" in section
    assert "best5_trajectories.png" not in section, "a figure that is not there is not shown"
    missing = comparison_section(tmp_path / "compare_intersection", "intersection", relative_to=tmp_path)
    assert missing.startswith("## Intersection\n\nNo comparison at today's code yet")


def test_the_front_page_table_gives_each_baseline_the_p_value_of_its_difference(tmp_path):
    _, record = _record(tmp_path)
    lines = front_page_table(record, "point").splitlines()
    assert lines[0] == "| POINT, method | seeds | agents at the goal | route classes among them | QD-score |"
    assert lines[2] == "| HTSE | 3 | 0.60 [0.50, 0.70] | n/a | n/a |"
    assert lines[3] == "| QD-PPO | 2 | 0.20 [0.10, 0.30] (p = 0.030) | n/a | n/a |"
