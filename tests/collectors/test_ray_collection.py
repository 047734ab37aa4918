"""Population collection on Ray workers: the same batches as the workers' environments collected here, and a
recipe whose simulators (one SUMO per process) live on Ray workers. One local Ray cluster serves the module."""

from __future__ import annotations

import functools
import json
import subprocess
import sys

import pytest
import torch
from helpers import ROOT
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType

from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.envs import PointEnv
from torchrl_htse.experiment import PopulationConfig
from torchrl_htse.modules import make_population_actor

# pytest-xdist (make test): one local Ray cluster at a time on the machine
pytestmark = pytest.mark.xdist_group("ray")

N, E = 3, 2


def point_env(seed: int) -> functools.partial:
    """A picklable factory that Ray workers can import (a test module is not importable there)."""
    return functools.partial(PointEnv, (N, E), seed=seed)


def collect(create_env_fn, nets, **kwargs) -> list:
    """Two deterministic batches, the agents' weights halved (and pushed) after the first."""
    actor = make_population_actor(nets, PointEnv(1).action_spec_unbatched)
    collector = PopulationCollector(
        create_env_fn, actor, exploration_type=ExplorationType.DETERMINISTIC, **kwargs
    )
    batches = []
    for batch in collector:
        batches.append(batch.clone())
        with torch.no_grad():
            for p in collector.population.parameters():
                p.mul_(0.5)
        collector.update_policy_weights_()
    collector.shutdown()
    return batches


def test_ray_workers_collect_what_their_environments_give_here_with_the_current_weights(ray_address):
    torch.manual_seed(0)
    nets = [TensorDictModule(nn.Sequential(nn.Linear(6, 4), NormalParamExtractor()), ["observation"], ["loc", "scale"]) for _ in range(N)]  # fmt: skip
    seeds = (10, 11)
    remote = collect(
        [point_env(s) for s in seeds], nets, frames_per_batch=2 * N * E * 5,
        total_frames=2 * 2 * N * E * 5, num_workers=2, backend="ray", ray_address=ray_address,
    )  # fmt: skip
    here = [collect(point_env(s), nets, frames_per_batch=N * E * 5, total_frames=2 * N * E * 5) for s in seeds]  # fmt: skip
    assert len(remote) == 2
    for i, batch in enumerate(remote):
        assert batch.batch_size == (N, 2 * E, 5) and batch["agent"][:, 0, 0].tolist() == [0, 1, 2]
        joined = torch.cat([here[0][i], here[1][i]], dim=1)  # worker w's environments after worker w - 1's
        for key in (("next", "position"), "action", ("next", "reward")):
            assert torch.equal(batch[key], joined[key]), key
    assert not torch.equal(remote[0]["action"], remote[1]["action"] * 0), "the second batch is not empty"


def test_a_recipe_collects_the_intersection_on_ray_workers(ray_address, tmp_path):
    """Each worker has its own SUMO simulation; the run ends with the usual summary and zoo."""
    command = [
        sys.executable, str(ROOT / "recipes" / "dvd_ppo.py"), "--env", "intersection", "--num-agents", "4",
        "--envs-per-agent", "2", "--steps-per-iteration", "40", "--iterations", "2", "--eval-interval", "2",
        "--checkpoint-interval", "2", "--no-progress", "--collector-workers", "2", "--ray", ray_address,
        "--runs", str(tmp_path),
    ]  # fmt: skip
    result = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False, cwd=ROOT)
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    config = json.loads((run / "config.json").read_text())
    assert config["collector_workers"] == 2 and config["ray"] == ray_address
    summary = json.loads((run / "summary.json").read_text())
    assert {"collision_rate", "success_rate"} <= set(summary["final"]) and (run / "zoo.pt").exists()
    rows = (run / "metrics.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in rows[1:]] == ["1", "2"]


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"collector_workers": 3}, "collector_workers must divide envs_per_agent"),
        ({"collector_workers": 0}, "collector_workers must be a positive int"),
        ({"ray": ""}, "ray must be None, 'local' or a Ray cluster address"),
    ],
)
def test_collection_settings_are_checked_at_once(fields, message):
    with pytest.raises(ValueError, match=message):
        PopulationConfig(envs_per_agent=16, **fields).validate()


def test_the_collector_refuses_a_backend_it_does_not_know():
    actor = make_population_actor([TensorDictModule(nn.Sequential(nn.Linear(6, 4), NormalParamExtractor()), ["observation"], ["loc", "scale"]) for _ in range(N)], PointEnv(1).action_spec_unbatched)  # fmt: skip
    with pytest.raises(ValueError, match="backend: expected one of"):
        PopulationCollector(point_env(0), actor, frames_per_batch=N * E, num_workers=2, backend="dask")
    with pytest.raises(ValueError, match="worker_cpus"):
        PopulationCollector(point_env(0), actor, frames_per_batch=N * E, backend="ray", worker_cpus=0)


def test_one_ray_worker_moves_the_simulation_out_of_this_process(ray_address):
    torch.manual_seed(1)
    nets = [TensorDictModule(nn.Sequential(nn.Linear(6, 4), NormalParamExtractor()), ["observation"], ["loc", "scale"]) for _ in range(N)]  # fmt: skip
    kwargs = {"frames_per_batch": N * E * 5, "total_frames": 2 * N * E * 5}
    remote = collect(point_env(3), nets, num_workers=1, backend="ray", ray_address=ray_address, **kwargs)
    here = collect(point_env(3), nets, **kwargs)
    assert [b.batch_size for b in remote] == [b.batch_size for b in here] == [torch.Size([N, E, 5])] * 2
    assert all(torch.equal(r["next", "position"], h["next", "position"]) for r, h in zip(remote, here))
