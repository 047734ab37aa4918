"""torchrl_htse.comparison's equal tuning: the same sweep for every method at the comparison's budget, and the pick."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from torchrl_htse.comparison import (
    OWN_GRIDS,
    SHARED_FIELDS,
    choice_table,
    pick_cell,
    tuned_methods,
    tuning_budget,
    tuning_dir,
    tuning_specs,
)
from torchrl_htse.study import sweep_rows

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--num-agents", "4", "--iterations", "2"]


def _last_value(args: list[str]):
    """``value(flag)``: what follows the last ``flag`` in ``args`` (the one argparse keeps)."""
    return lambda flag: args[len(args) - args[::-1].index(flag)]


def test_every_method_runs_the_same_grid_at_the_same_budget(tmp_path, monkeypatch):
    # each recipe's grid fields are checked against its --help (tests/study/test_sweep.py runs that check)
    checked = []
    monkeypatch.setattr(
        "torchrl_htse.comparison._tuning.check_grid_fields",
        lambda script, grid: checked.append((script.name, grid)),
    )
    grid = {"gae_lambda": ["0.95", "1.0"]}
    runs = tuning_specs(
        "maze",
        grid,
        [100, 101],
        tmp_path,
        recipes=ROOT / "recipes",
        extra=TINY,
        htse_extra=["--data-frames", "3200"],
    )
    assert len(runs) == 4 * 2 * 2 and len({r.name for r in runs}) == len(runs)
    assert checked == [
        ("htse_point.py", grid),
        ("dvd_ppo.py", grid),
        ("qd_ppo.py", grid),
        ("map_elites.py", OWN_GRIDS["MAP-Elites"]),
    ], "MAP-Elites has no GAE: it sweeps its own knob"
    for run in runs:
        args = list(run.args)
        value = _last_value(args)
        htse, map_elites = run.script.name == "htse_point.py", run.script.name == "map_elites.py"
        assert value("--env") == "maze"
        if map_elites:
            assert value("--iso-sigma") in ("0.005", "0.02") and "--gae-lambda" not in args
        else:
            assert value("--gae-lambda") in ("0.95", "1.0") and "--iso-sigma" not in args
        # MAZE's budget (1,200 iterations of 100 steps), with what the flags after -- change of it
        assert (value("--steps-per-iteration"), value("--iterations"), value("--num-agents")) == (
            "100",
            "2",
            "4",
        )
        assert ("--data-frames" in args) == htse, "HTSE-only flags go to HTSE's runs only"
        assert run.expect["iterations"] == 2 and run.expect["steps_per_iteration"] == 100
        assert run.folder.parent.parent.parent.name in ("htse_maze", "dvd_maze", "qd_maze", "me_maze")

    # a task without a descriptor box tunes no MAP-Elites; a method can be left out, an unknown one is refused
    assert tuned_methods("intersection") == ["HTSE", "DvD-PPO", "QD-PPO"]
    some = tuning_specs("maze", grid, [100], tmp_path, recipes=ROOT / "recipes", methods=["QD-PPO"])
    assert [r.name for r in some] == ["QD-PPO gae_lambda=0.95 seed 100", "QD-PPO gae_lambda=1.0 seed 100"]
    with pytest.raises(ValueError, match=r"methods: \['HTSE-paper'\] are not tuned"):
        tuning_specs("maze", grid, [100], tmp_path, recipes=ROOT / "recipes", methods=["HTSE-paper"])


def test_the_tuning_budget_is_the_comparisons_with_what_the_flags_change():
    budget = tuning_budget("maze")
    assert set(budget) == set(SHARED_FIELDS), "the population budget, not HTSE's own fields"
    assert (budget["steps_per_iteration"], budget["iterations"]) == (100, 1200), "MAZE's"
    changed = tuning_budget("maze", ["--iterations", "2", "--lr", "1e-3"])
    assert changed == {**budget, "iterations": 2}, "only the budget's own fields count"
    assert tuning_dir(Path("tuning_maze"), "QD-PPO", "maze") == Path("tuning_maze/qd_maze")
    with pytest.raises(ValueError, match="method must be one of"):
        tuning_dir(Path("tuning_maze"), "PPO", "maze")


def _finished(
    folder: Path, cell: str, seed: int, success: float, qd: float | None, median: float = -1.0
) -> None:
    run = folder / "runs" / cell / f"seed{seed}" / "run-1"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"seed": seed}))
    final = {"success_rate": success, "median_return": median}
    if qd is not None:
        final["qd_score"] = qd
    (run / "summary.json").write_text(json.dumps({"final": final, "commit": "abc1234"}))


def test_each_method_gets_the_cell_with_the_best_success_then_qd_score(tmp_path):
    for seed, (a, b) in zip((100, 101), [(0.2, 0.4), (0.2, 0.0)]):  # DvD-PPO: 0.2 both, QD-score decides
        _finished(tmp_path / "dvd_maze", "gae_lambda=0.95", seed, a, 10.0)
        _finished(tmp_path / "dvd_maze", "gae_lambda=1.0", seed, b, 20.0)
    _finished(tmp_path / "qd_maze", "gae_lambda=0.95", 100, 0.5, 1.0)
    _finished(tmp_path / "qd_maze", "gae_lambda=1.0", 100, 0.1, 99.0)
    dvd, qd = (
        sweep_rows(tmp_path / "dvd_maze", "success_rate"),
        sweep_rows(tmp_path / "qd_maze", "success_rate"),
    )
    assert pick_cell(dvd)["cell"] == "gae_lambda=1.0" and pick_cell(qd)["cell"] == "gae_lambda=0.95"
    choices = {
        "DvD-PPO": {"picked": "gae_lambda=1.0", "rows": dvd},
        "QD-PPO": {"picked": "gae_lambda=0.95", "rows": qd},
    }
    table = choice_table(choices, "maze")
    assert "| DvD-PPO | gae_lambda=1.0 | 100, 101 | 0.20 ± 0.28 | 20 ± 0 | -1.0 ± 0.0 | yes |" in table
    assert "| QD-PPO | gae_lambda=1.0 | 100 | 0.10 ± 0.00 | 99 ± 0 | -1.0 ± 0.0 |  |" in table
    assert table.count("| yes |") == 2
    with pytest.raises(ValueError, match="rows: no cell has a finished run"):
        pick_cell([])


def test_without_a_qd_score_a_tie_goes_to_the_higher_median_return(tmp_path):
    # the intersection keeps no archive: its runs have no QD-score; 0.9 has the best median return, but
    # lower success; 0.95 and 1.0 the same mean success (their float32 means differ in the 8th digit)
    rates = {"gae_lambda=0.9": 0.4, "gae_lambda=0.95": 0.6000000238418579}  # float32 rates, as recipes write
    for cell, median in (("gae_lambda=0.95", -88.0), ("gae_lambda=1.0", -76.0), ("gae_lambda=0.9", -70.0)):
        for seed in (100, 101):
            success = rates.get(cell, 0.5 if seed == 100 else 0.699999988079071)
            _finished(tmp_path, cell, seed, success, None, median)
    rows = sweep_rows(tmp_path, "success_rate")
    assert pick_cell(rows)["cell"] == "gae_lambda=1.0"
    table = choice_table({"DvD-PPO": {"picked": "gae_lambda=1.0", "rows": rows}}, "intersection")
    assert "| DvD-PPO | gae_lambda=0.95 | 100, 101 | 0.60 ± 0.00 | n/a | -88.0 ± 0.0 |  |" in table
