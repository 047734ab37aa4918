"""benchmarks/dpp_replay.py: the runs it asks for, and the table it makes of finished ones."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
from helpers import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))  # dpp_replay imports its siblings
_spec = importlib.util.spec_from_file_location("dpp_replay", ROOT / "benchmarks" / "dpp_replay.py")
dpp_replay = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(dpp_replay)


def _finished(
    out: Path, task: str, replay: str, seed: int, ret: float, success: float, coverage: float
) -> None:
    run = dpp_replay.seed_folder(out, task, replay, seed) / f"sac_{replay}-20261220-000000"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"replay": replay, "seed": seed, "env": task}))
    summary = {
        "final": {"return": ret, "success_rate": success},
        "replay_coverage": coverage,
        "commit": "abc1234",
    }
    (run / "summary.json").write_text(json.dumps(summary))
    (run / "eval.csv").write_text(f"iteration,eval/return\n10,{ret - 5}\n20,{ret}\n")
    (run.parent / "wall_time.json").write_text(json.dumps({"wall_time_s": 100.0 + seed}))


def test_every_task_replay_and_seed_is_one_run_with_only_the_replay_changed(tmp_path):
    specs = dpp_replay.specs(
        tmp_path, ["point", "gym:Pendulum-v1"], ["uniform", "dpp"], [100, 101], ["--iterations", "5"]
    )
    assert len(specs) == 8
    pendulum = [s for s in specs if "Pendulum" in s.name]
    assert all("--position-key" in s.args and s.args[-2:] == ("--iterations", "5") for s in pendulum)
    assert {s.folder.relative_to(tmp_path).as_posix() for s in specs if s.name.startswith("point dpp")} == {
        "point/dpp/seed100",
        "point/dpp/seed101",
    }
    assert specs[0].expect == {"replay": "uniform", "seed": 100, "env": "point"}


def test_the_table_tests_each_replay_against_uniform(tmp_path):
    for seed in range(3):
        _finished(tmp_path, "point", "uniform", seed, ret=-100.0 - seed, success=0.0, coverage=0.1)
        _finished(tmp_path, "point", "dpp", seed, ret=-50.0 - seed, success=0.5, coverage=0.3)
    rows = dpp_replay.rows(tmp_path, ["point"], ["uniform", "prioritized", "dpp"])
    assert [r["replay"] for r in rows] == ["uniform", "dpp"], "a replay without runs is left out"
    uniform, dpp = rows
    assert dpp["return"]["mean"] == pytest.approx(-51.0) and uniform["return"]["values"] == [
        -100.0,
        -101.0,
        -102.0,
    ]
    assert dpp["return"]["p_vs_uniform"] == pytest.approx(0.1), "3 against 3: the smallest exact p is 2 / 20"
    assert "p_vs_uniform" not in uniform["return"] and dpp["replay_coverage"] == pytest.approx(0.3)
    assert dpp["wall_time_s"] == pytest.approx(101.0)
    text = dpp_replay.markdown(rows)
    assert "| point | dpp | 3 | -51.0 [" in text and "p = 0.100" in text
    dpp_replay.aggregate(tmp_path, ["point"], ["uniform", "dpp"])
    assert (tmp_path / "curves.png").stat().st_size > 0
    assert json.loads((tmp_path / "dpp_replay.json").read_text())["commit"] == "abc1234"


def test_only_the_published_study_updates_the_docs_figure(tmp_path, monkeypatch):
    published, elsewhere = tmp_path / "published", tmp_path / "working"
    for out in (published, elsewhere):
        for seed in range(2):
            _finished(out, "point", "uniform", seed, ret=-100.0 - seed, success=0.0, coverage=0.1)
    monkeypatch.setattr(dpp_replay, "OUT", published)
    monkeypatch.setattr(dpp_replay, "DOCS_FIGURE", tmp_path / "docs" / "img" / "curves.png")
    dpp_replay.aggregate(elsewhere, ["point"], ["uniform"])
    assert not dpp_replay.DOCS_FIGURE.exists(), "a working folder's table leaves the docs alone"
    dpp_replay.aggregate(published, ["point"], ["uniform"])
    assert dpp_replay.DOCS_FIGURE.read_bytes() == (published / "curves.png").read_bytes()


def test_the_tuning_gives_each_replay_two_values_of_its_own_knob_on_the_tuning_seeds(tmp_path):
    specs = dpp_replay.tuning_specs(tmp_path, ["point", "maze"], ["uniform", "prioritized", "dpp"], [])
    assert len(specs) == 2 * 3 * 2 * 2 and len({s.name for s in specs}) == len(specs)
    theta = [s for s in specs if "dpp_theta=0.8" in s.name and s.name.startswith("point")]
    assert {s.folder.relative_to(tmp_path).as_posix() for s in theta} == {
        "dpp/dpp_theta=0.8/point/dpp/seed100",
        "dpp/dpp_theta=0.8/point/dpp/seed101",
    }
    assert all(s.args[-2:] == ("--dpp-theta", "0.8") for s in theta)
    uniform = [s for s in specs if " uniform " in s.name]
    assert {s.args[-1] for s in uniform} == {"0.0003", "0.001"} and all("--lr" in s.args for s in uniform)


def test_the_tuning_picks_success_then_return_and_the_seeds_take_the_pick(tmp_path):
    cells = {"dpp_theta=0.5": (0.5, -40.0), "dpp_theta=0.8": (0.5, -30.0)}
    for cell, (success, ret) in cells.items():
        for seed in dpp_replay.TUNING_SEEDS:
            _finished(tmp_path / "dpp" / cell, "point", "dpp", seed, ret=ret, success=success, coverage=0.2)
    _finished(tmp_path / "uniform" / "lr=0.001", "point", "uniform", 100, ret=0.0, success=1.0, coverage=0.1)
    for seed in dpp_replay.TUNING_SEEDS:
        _finished(
            tmp_path / "uniform" / "lr=0.0003", "point", "uniform", seed, ret=-9.0, success=0.0, coverage=0.1
        )
    choice = dpp_replay.aggregate_tuning(tmp_path, ["point"], ["uniform", "prioritized", "dpp"])
    assert choice["point"]["dpp"]["picked"] == "dpp_theta=0.8", "equal success: the higher return"
    assert choice["point"]["uniform"]["picked"] == "lr=0.0003", "a cell missing a seed is not picked"
    assert "prioritized" not in choice["point"]
    assert "**dpp_theta=0.8**" in (tmp_path / "choice.md").read_text()
    tuned = dpp_replay.read_choice(tmp_path / "choice.json")
    assert tuned == {"point": {"uniform": ["--lr", "0.0003"], "dpp": ["--dpp-theta", "0.8"]}}
    runs = dpp_replay.specs(
        tmp_path / "final", ["point"], ["uniform", "dpp"], [0], ["--iterations", "5"], tuned
    )
    assert runs[1].args[-4:] == ("--dpp-theta", "0.8", "--iterations", "5")
    assert dpp_replay.read_choice(tmp_path / "missing.json") == {}
