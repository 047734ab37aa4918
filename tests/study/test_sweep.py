"""torchrl_htse.study's sweeps: the grid, its runs, and each cell's final metrics over seeds."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from torchrl_htse.study import (
    check_grid_fields,
    grid_cells,
    parse_grid,
    sweep_commits,
    sweep_rows,
    sweep_specs,
    sweep_table,
)


def _finished(out: Path, cell: str, seed: int, final: dict, commit: str | None = "abc1234") -> Path:
    run = out / "runs" / cell / f"seed{seed}" / "run-1"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"seed": seed}))
    (run / "summary.json").write_text(json.dumps({"final": final, **({"commit": commit} if commit else {})}))
    return run


def test_a_grid_is_every_combination_of_its_fields_in_order():
    grid = parse_grid(["gae_lambda=0.95, 1.0", "lr=3e-4,1e-3"])
    assert grid == {"gae_lambda": ["0.95", "1.0"], "lr": ["3e-4", "1e-3"]}
    assert grid_cells(grid) == [
        {"gae_lambda": "0.95", "lr": "3e-4"},
        {"gae_lambda": "0.95", "lr": "1e-3"},
        {"gae_lambda": "1.0", "lr": "3e-4"},
        {"gae_lambda": "1.0", "lr": "1e-3"},
    ]


@pytest.mark.parametrize(
    ("items", "message"),
    [
        (["gae_lambda"], "--grid takes FIELD=V1,V2"),
        (["gae_lambda="], "--grid takes FIELD=V1,V2"),
        (["lr=1e-3", "lr=3e-4"], "given twice"),
        (["seed=1,2"], "set by the sweep itself"),
    ],
)
def test_a_bad_grid_is_refused_naming_the_flag(items, message):
    with pytest.raises(ValueError, match=message):
        parse_grid(items)


def test_every_run_of_a_sweep_expects_its_env_seed_and_cell(tmp_path):
    specs = sweep_specs(
        Path("recipes/qd_ppo.py"), {"lr": ["1e-3"], "num_agents": ["4", "8"]}, [0, 1], "maze", tmp_path
    )
    assert [s.name for s in specs] == [
        "lr=1e-3+num_agents=4 seed 0",
        "lr=1e-3+num_agents=4 seed 1",
        "lr=1e-3+num_agents=8 seed 0",
        "lr=1e-3+num_agents=8 seed 1",
    ]
    last = specs[-1]
    assert last.folder == tmp_path / "runs" / "lr=1e-3+num_agents=8" / "seed1"
    assert last.args == ("--env", "maze", "--seed", "1", "--lr", "1e-3", "--num-agents", "8")
    assert last.expect == {"env": "maze", "seed": 1, "lr": 0.001, "num_agents": 8}, (
        "as config.json holds them"
    )


def test_sweep_rows_average_each_cell_over_its_finished_seeds_best_first(tmp_path):
    _finished(tmp_path, "gae_lambda=0.95", 100, {"success_rate": 0.2, "qd_score": 10.0, "task": "maze"})
    _finished(tmp_path, "gae_lambda=0.95", 101, {"success_rate": 0.4, "qd_score": 14.0})
    _finished(tmp_path, "gae_lambda=1.0", 100, {"success_rate": 0.5})
    (tmp_path / "runs" / "gae_lambda=0.9" / "seed100" / "run-1").mkdir(parents=True)  # not finished
    rows = sweep_rows(tmp_path, rank_by="success_rate")
    assert [r["cell"] for r in rows] == ["gae_lambda=1.0", "gae_lambda=0.95"], "unfinished cells left out"
    slow = rows[1]
    assert slow["fields"] == {"gae_lambda": "0.95"} and slow["seeds"] == [100, 101]
    assert slow["metrics"]["success_rate"]["mean"] == pytest.approx(0.3)
    assert slow["metrics"]["success_rate"]["std"] == pytest.approx(math.sqrt(0.02))
    assert "task" not in slow["metrics"], "only numbers are averaged"
    assert rows[0]["metrics"]["success_rate"]["std"] == 0.0, "one seed: no spread"
    assert slow["runs"] == ["runs/gae_lambda=0.95/seed100/run-1", "runs/gae_lambda=0.95/seed101/run-1"]
    assert sweep_rows(tmp_path, rank_by="qd_score")[0]["cell"] == "gae_lambda=0.95"
    assert sweep_rows(tmp_path / "elsewhere") == [], "no runs/ folder: no rows"


def test_the_sweep_table_puts_the_ranking_metric_first_and_says_what_is_missing(tmp_path):
    _finished(tmp_path, "lr=1e-3", 0, {"success_rate": 0.25, "qd_score": 2490.0})
    _finished(tmp_path, "lr=3e-4", 0, {"success_rate": 0.5})
    table = sweep_table(sweep_rows(tmp_path, "success_rate"), "success_rate")
    lines = table.splitlines()
    assert lines[0] == "| lr | seeds | success_rate | qd_score |"
    assert lines[2:4] == ["| 3e-4 | 1 | 0.5 ± 0 | n/a |", "| 1e-3 | 1 | 0.25 ± 0 | 2.49e+03 ± 0 |"]
    assert table.endswith("mean ± std over seeds; best success_rate first.\n")


def test_sweep_commits_name_the_code_of_the_runs_that_recorded_it(tmp_path):
    _finished(tmp_path, "lr=1e-3", 0, {"success_rate": 0.1}, commit="abc1234")
    _finished(tmp_path, "lr=1e-3", 1, {"success_rate": 0.1}, commit=None)  # from before summaries had it
    _finished(tmp_path, "lr=3e-4", 0, {"success_rate": 0.1}, commit="def5678")
    assert sweep_commits(tmp_path, sweep_rows(tmp_path)) == {"abc1234", "def5678"}


def test_grid_fields_must_be_flags_of_the_recipe(tmp_path):
    script = tmp_path / "recipe.py"
    script.write_text(  # as the recipes' --help lists them, a boolean field with its negation
        "print('options:\\n  --gae-lambda FLOAT\\n  --lr FLOAT\\n  --keep-successful, --no-keep-successful')\n"
    )
    check_grid_fields(script, {"gae_lambda": ["1.0"], "lr": ["1e-3"], "keep_successful": ["true"]})
    with pytest.raises(ValueError, match=r"--grid fields \['clip'\] are not flags of"):
        check_grid_fields(script, {"gae_lambda": ["1.0"], "clip": ["0.2"]})
    broken = tmp_path / "broken.py"
    broken.write_text("raise SystemExit('no --help here')\n")
    with pytest.raises(ValueError, match="--help failed"):
        check_grid_fields(broken, {"lr": ["1e-3"]})
