"""benchmarks/compare.py end to end: two seeds of three methods with a tiny budget, MAP-Elites beside them, then
the table alone.

What it calls (reading runs, statistics, tables, pages) is tested in ``tests/comparison/`` and ``tests/study/``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import ROOT, TINY_COMPARISON, TINY_METHODS

# one worker makes the comparison the Ray tests compare against (tests/conftest.py's tiny_point_comparison)
pytestmark = pytest.mark.xdist_group("ray")


def run_script(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / name), *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        cwd=ROOT,
    )


def run_compare(*args: str) -> subprocess.CompletedProcess:
    return run_script("compare.py", *args)


def table_cells(out: Path, table: int = 0) -> dict[str, list[str]]:
    """The rows of the ``table``-th table of table.md (0: the methods, 1: the run archives, 2: HTSE against the
    baselines, 3: routes)."""
    tables = [t for t in (out / "table.md").read_text().split("\n\n") if t.startswith("| ")]
    lines = [line for line in tables[table].splitlines() if line.startswith("| ")]
    rows = [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[1:]]
    return {row[0] if table != 2 else f"{row[0]} vs {row[2].split()[0]}": row[1:] for row in rows}


def test_compare_runs_every_method_and_aggregates(tiny_point_comparison, tmp_path):
    made, result = tiny_point_comparison
    out = Path(shutil.copytree(made, tmp_path / "compare_point"))  # this test runs more seeds into it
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

    # the archive of every agent each run evaluated: the summaries' run_archive, over seeds
    archives = table_cells(out, 1)
    assert list(archives) == ["HTSE", "DvD-PPO", "QD-PPO"] and all(
        cells[0] == "2" for cells in archives.values()
    )
    metrics = ("success_rate", "routes_successful", "qd_score", "run_archive/qd_score")
    tests = table_cells(out, 2)
    assert set(tests) == {f"{m} vs {b}" for m in metrics for b in ("DvD-PPO", "QD-PPO")}
    assert all(cells[-1] in ("yes", "no") and 0 < float(cells[-2]) <= 1 for cells in tests.values())

    routes = table_cells(out, 3)  # route classes among the agents at the goal, per method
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
    assert len(payload["tests"]) == 8 and all(row["configs"] for row in payload["results"])
    assert [row["method"] for row in payload["archives"]] == ["HTSE", "DvD-PPO", "QD-PPO"]
    assert [row["method"] for row in payload["results"]] == ["HTSE", "DvD-PPO", "QD-PPO"]
    assert all(row["seeds"] == [0, 1] for row in payload["results"])

    # the results page: the table, what is significant in words, the figures; a task not compared says so
    readme = tmp_path / "repository" / "README.md"
    readme.parent.mkdir()
    readme.write_text("# front\n<!-- results:start -->\nold\n<!-- results:end -->\nafter\n")
    written = run_script("results_page.py", "--results", str(tmp_path), "--tasks", "point", "maze", "--readme", str(readme))  # fmt: skip
    assert written.returncode == 0, written.stderr[-3000:]
    page = (tmp_path / "README.md").read_text()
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
    again = run_compare("--seeds", "2", "--out-dir", str(out), *TINY_COMPARISON, *TINY_METHODS)
    assert again.returncode == 0 and again.stdout.count("done already") == 6, again.stdout
    # --methods runs only those methods; the table still shows every method with finished runs. MAP-Elites
    # trains no population: it is in the archive table and tested there, at the same frames
    some = ("--methods", "DvD-PPO", "MAP-Elites")
    dvd_only = run_compare("--seeds", "3", *some, "--jobs", "2", "--out-dir", str(out), *TINY_COMPARISON)
    assert dvd_only.returncode == 0, dvd_only.stderr[-3000:]
    assert dvd_only.stdout.count("done already") == 2 and "DvD-PPO seed 2: running" in dvd_only.stdout
    assert "HTSE seed 2" not in dvd_only.stdout and "QD-PPO seed 2" not in dvd_only.stdout
    assert [cells[0] for cells in table_cells(out).values()] == ["2", "3", "2"]
    archives = table_cells(out, 1)
    assert [cells[0] for cells in archives.values()] == ["2", "3", "2", "3"] and list(archives)[
        -1
    ] == "MAP-Elites"
    frames = [
        json.loads(f.read_text())["frames"]
        for f in (out / "runs" / "MAP-Elites").glob("seed*/*/summary.json")
    ]
    assert len(frames) == 3 and min(frames) >= 640, (
        "MAP-Elites evaluates until it has used the PPO methods' frames"
    )
    assert archives["MAP-Elites"][-1] == f"{sum(frames) / 3:,.0f}"
    assert {key for key in table_cells(out, 2) if "MAP-Elites" in key} == {
        "run_archive/qd_score vs MAP-Elites"
    }
    assert (out / "archive_heatmaps.png").exists()
    other = run_compare(
        "--seeds", "1", "--out-dir", str(out), *TINY_COMPARISON, "--iterations", "3", *TINY_METHODS
    )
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
        "python benchmarks/compare.py --seeds 3 --methods DvD-PPO MAP-Elites --jobs 2",
    ], "every command line that ran runs, in order; a table refresh is not one of them"
    assert refreshed["table_command"].startswith("python benchmarks/compare.py --table-only")
