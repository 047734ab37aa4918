"""benchmarks/compare.py end to end: two seeds of the three methods with a tiny budget, then the table alone."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

TINY = [
    "--num-agents", "4", "--envs-per-agent", "2", "--steps-per-iteration", "40", "--iterations", "2",
    "--eval-interval", "1", "--checkpoint-interval", "2",
    "--data-frames", "3200", "--data-envs", "16", "--embedding-steps", "5", "--embedding-hidden", "16",
    "--num-keep", "2", "--selection-interval", "2",
]  # fmt: skip


def run_compare(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "compare.py"), *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        cwd=ROOT,
    )


def table_cells(out: Path, table: int = 0) -> dict[str, list[str]]:
    """The rows of the ``table``-th table of table.md (0: the methods, 1: HTSE against the baselines, 2: routes)."""
    tables = [t for t in (out / "table.md").read_text().split("\n\n") if t.startswith("| ")]
    lines = [line for line in tables[table].splitlines() if line.startswith("| ")]
    rows = [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[1:]]
    return {row[0] if table != 1 else f"{row[0]} vs {row[2].split()[0]}": row[1:] for row in rows}


sys.path.insert(0, str(ROOT / "benchmarks"))
from compare import (  # noqa: E402
    TABLE_METRICS,
    bootstrap_mean_interval,
    markdown_table,
    permutation_test,
    route_seed_counts,
    routes_table,
    table_rows,
)


def _fake_run(success: float, before_recall: float | None) -> dict:
    final = {key: success for key, _ in TABLE_METRICS}
    return {
        "summary": {"final": final, "reached_goal": [success > 0]},
        "config": {"final_recall": before_recall is not None},
        "before_recall": before_recall,
        "wall_time_s": 1.0,
        "process_wall_time": True,
        "ppo_frames": 10,
        "data_frames": 0,
    }


def test_the_table_says_what_the_population_held_before_a_final_recall():
    results = {
        "HTSE": {0: _fake_run(0.1, 0.0), 1: _fake_run(0.2, 0.1), 2: _fake_run(0.0, 0.0)},
        "DvD-PPO": {0: _fake_run(0.1, None)},
    }
    rows = table_rows(results)
    assert rows[0]["before_recall"]["seeds_with_success"] == 1 and rows[1]["before_recall"] is None
    table = markdown_table(rows, "maze")
    assert "HTSE's final population is the one after its final recall" in table
    assert "had 0.03 of its agents at the goal on average, and an agent at the goal in 1 of 3 runs" in table
    assert "DvD-PPO's final population" not in table


def test_route_counts_say_in_how_many_seeds_each_route_reached_the_goal():
    def run(routes, reached):
        return {"summary": {"routes": routes, "reached_goal": reached}}

    runs = {
        0: run(["above", "below", "did not pass"], [True, True, False]),
        1: run(["above", "above", "did not pass"], [True, False, False]),
        2: run(["below", "did not pass"], [False, False]),  # a route taken, but not to the goal
    }
    assert route_seed_counts(runs) == {"above": 2, "below": 1}
    assert route_seed_counts(runs, together=True) == {"above": 1, "above + below": 1, "none": 1}
    assert route_seed_counts({0: {"summary": {"routes": None, "reached_goal": None}}}) is None


def test_routes_table_keeps_its_four_columns_when_a_route_label_holds_a_pipe():
    maze_route = "wall 1: gap 3 of 3 | wall 2: gap 2 of 2 | wall 3: gap 2 of 2"
    row = {
        "method": "HTSE",
        "seeds": [0, 1],
        "seeds_with_success": 2,
        "successful_routes": {maze_route: 2},
        "successful_route_sets": {maze_route: 2},
    }
    line = routes_table([row]).splitlines()[-1]
    cells = re.split(r"(?<!\\)\|", line)[1:-1]
    assert len(cells) == 4, line
    assert cells[2].strip() == maze_route.replace("|", "\\|") + " (2/2)"


def test_permutation_test_is_exact_on_small_samples_and_finds_a_clear_difference():
    assert permutation_test([1.0, 1.1, 0.9, 1.2, 1.0], [0.0, 0.1, -0.1, 0.2, 0.0]) == 2 / 252, (
        "the extreme split"
    )
    assert permutation_test([0.5] * 5, [0.5] * 5) == 1.0
    p = permutation_test([0.6, 0.5, 0.7, 0.4, 0.6], [0.5, 0.6, 0.4, 0.6, 0.5])
    assert 0.3 < p <= 1.0, "no difference to speak of"
    assert permutation_test([1.0] * 12, [0.0] * 12) < 0.001, "sampled splits when there are too many to list"


def test_bootstrap_interval_holds_the_mean_and_shrinks_with_less_spread():
    wide = bootstrap_mean_interval([0.0, 1.0, 0.2, 0.9, 0.5])
    narrow = bootstrap_mean_interval([0.5, 0.52, 0.48, 0.51, 0.49])
    assert wide[0] < 0.52 < wide[1] and narrow[0] < 0.5 < narrow[1]
    assert narrow[1] - narrow[0] < (wide[1] - wide[0]) / 10


def test_compare_runs_every_method_and_aggregates(tmp_path):
    out = tmp_path / "compare_point"
    result = run_compare("--seeds", "2", "--jobs", "2", "--out-dir", str(out), *TINY)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    assert "up to 2 runs at a time" in (out / "table.md").read_text()
    for name in ["median_agent_curve.png", "best5_trajectories.png", "table.md", "compare.json"]:
        assert (out / name).exists(), name

    rows = table_cells(out)
    assert list(rows) == ["HTSE", "DvD-PPO", "QD-PPO"]
    for method, cells in rows.items():
        seeds, median, success = cells[:3]
        assert seeds == "2", method
        for cell in (median, success):
            mean, interval = cell.split(" [")  # mean [95% bootstrap interval]
            low, high = (float(v) for v in interval.rstrip("]").split(", "))
            assert low <= float(mean) <= high, (method, cell)
    # same PPO budget (4 agents x 2 envs x 40 steps x 2 iterations); HTSE's data-policy frames on top
    assert rows["DvD-PPO"][-1] == rows["QD-PPO"][-1] == "640"
    assert rows["HTSE"][-1] == "3,840 (640 PPO + 3,200 data policy)"

    tests = table_cells(out, 1)
    assert set(tests) == {f"{m} vs {b}" for m in ("success_rate", "routes_successful", "qd_score") for b in ("DvD-PPO", "QD-PPO")}  # fmt: skip
    assert all(cells[-1] in ("yes", "no") and 0 < float(cells[-2]) <= 1 for cells in tests.values())

    routes = table_cells(out, 2)  # route classes among the agents at the goal, per method
    assert list(routes) == ["HTSE", "DvD-PPO", "QD-PPO"]
    payload = json.loads((out / "compare.json").read_text())
    for row in payload["results"]:
        reached = [
            any(json.loads((out / run / "summary.json").read_text())["reached_goal"]) for run in row["runs"]
        ]
        assert routes[row["method"]][0] == f"{sum(reached)}/2" == f"{row['seeds_with_success']}/2"
        assert isinstance(row["successful_routes"], dict)
        assert sum(row["successful_route_sets"].values()) == 2, "every seed has one set of route classes"
        assert routes[row["method"]][2] == ", ".join(
            f"{k} ({n}/2)" for k, n in row["successful_route_sets"].items()
        )

    assert payload["benchmark"] == "compare" and payload["env"] == "point"
    assert payload["commit"] and payload["command"].startswith("python benchmarks/compare.py --seeds 2")
    recorded = {json.loads((out / run / "summary.json").read_text())["commit"] for r in payload["results"] for run in r["runs"]}  # fmt: skip
    assert recorded == {payload["commit"]} == {c for r in payload["results"] for c in r["commits"].values()}
    assert len(payload["tests"]) == 6 and all(row["configs"] for row in payload["results"])
    assert [row["method"] for row in payload["results"]] == ["HTSE", "DvD-PPO", "QD-PPO"]
    assert all(row["seeds"] == [0, 1] for row in payload["results"])

    # the results page: the table, what is significant in words, the figures; a task not compared says so
    import results_page
    from results_page import write_results_page

    page = write_results_page(tmp_path, ("point", "maze")).read_text()
    assert f"Runs at commit `{payload['commit']}`" in page and (out / "table.md").read_text().strip() in page
    assert (
        page.count("- against DvD-PPO (2 and 2 seeds): ")
        == page.count("- against QD-PPO (2 and 2 seeds): ")
        == 1
    )
    assert (
        "(compare_point/median_agent_curve.png)" in page and "(compare_point/best5_trajectories.png)" in page
    )
    assert "## MAZE\n\nNo comparison at today's code yet" in page
    readme = tmp_path / "repository" / "README.md"
    readme.parent.mkdir()
    readme.write_text("# front\n<!-- results:start -->\nold\n<!-- results:end -->\nafter\n")
    results_page.main(["--results", str(tmp_path), "--tasks", "point", "maze", "--readme", str(readme)])
    front = readme.read_text()
    assert (
        "old" not in front
        and front.startswith("# front\n")
        and front.endswith("<!-- results:end -->\nafter\n")
    )
    assert [line.split(" | ")[0] for line in front.splitlines() if line.startswith("| ")][1:] == [
        "| HTSE",
        "| DvD-PPO",
        "| QD-PPO",
    ] and f"commit `{payload['commit']}`" in front

    # finished runs are skipped, not run again; a budget that differs from theirs is refused
    again = run_compare("--seeds", "2", "--out-dir", str(out), *TINY)
    assert again.returncode == 0 and again.stdout.count("done already") == 6, again.stdout
    # --methods runs only those methods; the table still shows every method with finished runs
    dvd_only = run_compare("--seeds", "3", "--methods", "DvD-PPO", "--out-dir", str(out), *TINY)
    assert dvd_only.returncode == 0, dvd_only.stderr[-3000:]
    assert dvd_only.stdout.count("done already") == 2 and "DvD-PPO seed 2: running" in dvd_only.stdout
    assert "HTSE seed 2" not in dvd_only.stdout and "QD-PPO seed 2" not in dvd_only.stdout
    assert [cells[0] for cells in table_cells(out).values()] == ["2", "3", "2"]
    other = run_compare("--seeds", "1", "--out-dir", str(out), *TINY, "--iterations", "3")
    assert other.returncode != 0 and "another budget" in other.stderr

    (out / "table.md").unlink()
    table = run_compare("--table-only", "--out-dir", str(out))
    assert table.returncode == 0, table.stderr[-3000:]
    assert list(table_cells(out)) == ["HTSE", "DvD-PPO", "QD-PPO"]
    refreshed = json.loads((out / "compare.json").read_text())
    assert refreshed["command"].startswith("python benchmarks/compare.py --seeds 3 --methods DvD-PPO")
    assert [c.split(" --out-dir")[0] for c in refreshed["commands"]] == [
        "python benchmarks/compare.py --seeds 2 --jobs 2",
        "python benchmarks/compare.py --seeds 2",
        "python benchmarks/compare.py --seeds 3 --methods DvD-PPO",
    ], "every command line that ran runs, in order; a table refresh is not one of them"
    assert refreshed["table_command"].startswith("python benchmarks/compare.py --table-only")
