"""benchmarks/replayed_terminals.py: the share of terminal transitions a run stores, and that uniform and DPP
sampling draw from its buffer."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys

import pytest
import torch
from helpers import ROOT
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

sys.path.insert(0, str(ROOT / "benchmarks"))  # replayed_terminals imports its siblings
_spec = importlib.util.spec_from_file_location(
    "replayed_terminals", ROOT / "benchmarks" / "replayed_terminals.py"
)
replayed_terminals = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(replayed_terminals)


def finished_run(study, replay: str, seed: int):
    """A run whose buffer holds 900 transitions at one spot and 100 terminal ones at the goal, far away."""
    recipe = replayed_terminals.load_recipe()
    cfg = recipe.Config(replay=replay, seed=seed, buffer_size=1000, batch_size=32, dpp_key="next.position")
    generator = torch.Generator().manual_seed(seed)
    terminated = torch.zeros(1000, 1, dtype=torch.bool)
    terminated[::10] = True
    position = 0.01 * torch.randn(1000, 2, generator=generator)
    position[terminated.squeeze(-1)] += torch.tensor([0.7, 0.0])
    data = TensorDict({"next": {"position": position, "terminated": terminated}}, batch_size=[1000])
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.buffer_size),
        sampler=recipe.make_sampler(cfg),
        batch_size=cfg.batch_size,
    )
    buffer.extend(data)
    run = study / "point" / replay / f"seed{seed}" / f"sac_{replay}-20261221-000000"
    (run / "checkpoints").mkdir(parents=True)
    config = {
        k: v for k, v in dataclasses.asdict(cfg).items() if isinstance(v, (str, int, float, bool, type(None)))
    }
    (run / "config.json").write_text(json.dumps(config))
    (run / "summary.json").write_text(json.dumps({"commit": "abc1234"}))
    torch.save({"replay": buffer.state_dict()}, run / "checkpoints" / "last.pt")


def test_dpp_draws_the_rare_goal_transitions_more_often_than_uniform_sampling(tmp_path):
    for replay, seed in (("uniform", 0), ("dpp", 1)):
        finished_run(tmp_path / "study", replay, seed)
    out = tmp_path / "replayed_terminals.json"
    replayed_terminals.main(
        [str(tmp_path / "study"), "--tasks", "point", "--batches", "50", "--out", str(out)]
    )
    payload = json.loads(out.read_text())
    rows = {r["replay"]: r for r in payload["results"]}
    assert set(rows) == {"uniform", "dpp"} and payload["commit"] == "abc1234"
    for row in rows.values():
        assert row["entries"] == 1000 and row["stored"] == pytest.approx(0.1)
        assert row["drawn_uniform"] == pytest.approx(0.1, abs=0.03)
        assert row["drawn_dpp"] > 1.5 * row["drawn_uniform"], "the goal's cluster is the diverse one"
        assert row["state_key"] == "next.position" and row["grid_cells"] == 100
        assert row["coverage_stored"] >= max(row["coverage_uniform"], row["coverage_dpp"])
    assert rows["dpp"]["coverage_dpp"] > rows["dpp"]["coverage_uniform"], "a DPP batch spreads wider"
    assert "| point | dpp | 1 | 10.000% |" in out.with_suffix(".md").read_text()


def test_the_state_grid_has_about_100_cells_over_the_stored_range_whatever_the_dimension():
    square = replayed_terminals.StateGrid(torch.tensor([[0.0, 0.0], [1.0, 1.0]]))
    assert (square.bins, square.cells) == (10, 100)
    assert square.share(torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.99, 0.99], [2.0, -1.0]])) == 0.03
    cube = replayed_terminals.StateGrid(torch.rand(500, 3))  # Pendulum's (cos, sin, velocity)
    assert (cube.bins, cube.cells) == (4, 64)
    assert cube.share(torch.rand(5000, 3)) == 1.0 and cube.share(torch.full((7, 3), 0.5)) == 1 / 64


def test_a_study_without_checkpoints_is_an_error(tmp_path):
    (tmp_path / "point").mkdir()
    with pytest.raises(SystemExit, match="no finished run with a checkpoint"):
        replayed_terminals.main([str(tmp_path), "--tasks", "point", "--out", str(tmp_path / "out.json")])
