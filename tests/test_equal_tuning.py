"""benchmarks/equal_tuning.py: the same sweep for every method at the comparison's budget, and the pick."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from equal_tuning import aggregate, specs  # noqa: E402

TINY = ["--num-agents", "4", "--iterations", "2"]


def _last_value(args: list[str]):
    """``value(flag)``: what follows the last ``flag`` in ``args`` (the one argparse keeps)."""
    return lambda flag: args[len(args) - args[::-1].index(flag)]


def test_every_method_runs_the_same_grid_at_the_same_budget(tmp_path):
    runs = specs(
        "maze", {"gae_lambda": ["0.95", "1.0"]}, [100, 101], tmp_path, TINY, ["--data-frames", "3200"]
    )
    assert len(runs) == 3 * 2 * 2 and len({r.name for r in runs}) == len(runs)
    for run in runs:
        args = list(run.args)
        value = _last_value(args)
        htse = run.script.name == "htse_point.py"
        assert value("--env") == "maze" and value("--gae-lambda") in ("0.95", "1.0")
        # MAZE's budget (1,200 iterations of 100 steps), with what the flags after -- change of it
        assert (value("--steps-per-iteration"), value("--iterations"), value("--num-agents")) == (
            "100",
            "2",
            "4",
        )
        assert ("--data-frames" in args) == htse, "HTSE-only flags go to HTSE's runs only"
        assert run.expect["iterations"] == 2 and run.expect["steps_per_iteration"] == 100
        assert run.folder.parent.parent.parent.name in ("htse_maze", "dvd_maze", "qd_maze")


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
    choices = aggregate(tmp_path, "maze")
    assert list(choices) == ["DvD-PPO", "QD-PPO"], "a method with no finished run is left out"
    assert (
        choices["DvD-PPO"]["picked"] == "gae_lambda=1.0" and choices["QD-PPO"]["picked"] == "gae_lambda=0.95"
    )
    payload = json.loads((tmp_path / "choice.json").read_text())
    assert (
        payload["commit"] == "abc1234"
        and payload["rule"] == "success_rate, then qd_score, then median_return"
    )
    table = (tmp_path / "choice.md").read_text()
    assert "| DvD-PPO | gae_lambda=1.0 | 100, 101 | 0.20 ± 0.28 | 20 ± 0 | -1.0 ± 0.0 | yes |" in table
    assert (tmp_path / "dvd_maze" / "sweep.md").exists(), "each method's own sweep table"
    sweep_payload = json.loads((tmp_path / "dvd_maze" / "sweep.json").read_text())
    assert sweep_payload["commit"] == "abc1234", "a sweep table names the commit of its runs, not its own"


def test_without_a_qd_score_a_tie_goes_to_the_higher_median_return(tmp_path):
    # the intersection keeps no archive: its runs have no QD-score; 0.9 has the best median return, but
    # lower success; 0.95 and 1.0 the same mean success (their float32 means differ in the 8th digit)
    for cell, median in (("gae_lambda=0.95", -88.0), ("gae_lambda=1.0", -76.0), ("gae_lambda=0.9", -70.0)):
        for seed in (100, 101):
            rates = {
                "gae_lambda=0.9": 0.4,
                "gae_lambda=0.95": 0.6000000238418579,
            }  # float32 rates, as recipes write
            success = rates.get(cell, 0.5 if seed == 100 else 0.699999988079071)
            _finished(tmp_path / "dvd_intersection", cell, seed, success, None, median)
    choices = aggregate(tmp_path, "intersection")
    assert choices["DvD-PPO"]["picked"] == "gae_lambda=1.0"
    assert (
        "| DvD-PPO | gae_lambda=0.95 | 100, 101 | 0.60 ± 0.00 | n/a | -88.0 ± 0.0 |  |"
        in (tmp_path / "choice.md").read_text()
    )
