"""The HTSE stages: the data policy the config names; make_meta_controller takes the config's settings."""

from __future__ import annotations

import torch

from torchrl_htse.experiment import RecipeRun, make_population
from torchrl_htse.htse import HTSEConfig, collect_trajectory_dataset, make_meta_controller
from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor


def test_meta_controller_takes_the_config_settings():
    cfg = HTSEConfig(
        num_agents=4, num_keep=2, selection_interval=3, theta=0.3, window=10, envs_per_agent=2,
        steps_per_iteration=8, seed=7, exploration_scale=0.5, selection="top_return",
    )  # fmt: skip
    vae = TrajectoryVAE.from_dims(6, z_dim=cfg.z_dim, hidden_size=8)
    z_actor = ZConditionedActor(6, 2, z_dim=cfg.z_dim, return_log_prob=True)
    population = make_population(
        cfg, [z_actor.clone_with_fixed_z(torch.zeros(cfg.z_dim)).module[0] for _ in range(cfg.num_agents)]
    )
    controller = make_meta_controller(cfg, z_actor, vae, population)
    assert (controller.num_keep, controller.interval, controller.theta, controller.window) == (2, 3, 0.3, 10)
    assert controller.eval_seed == 8 and controller.exploration_scale == 0.5 and controller.eval_steps == 200
    assert controller.ppo is population.ppo and controller.collector is population.collector
    assert controller.selection == "top_return"
    expected = torch.randn(4, cfg.z_dim, generator=torch.Generator().manual_seed(11))
    assert torch.equal(controller.sample_z(4), expected), "codes drawn from a generator seeded seed + 4"
    population.collector.shutdown()


def test_the_random_data_policy_fills_the_dataset_without_novelty_search(tmp_path):
    cfg = HTSEConfig(
        data_policy="random", data_envs=4, data_frames=1600, window=10, runs=str(tmp_path), progress=False
    )
    with RecipeRun(cfg, "htse") as run:
        dataset = collect_trajectory_dataset(cfg, run)
        header = (run.dir.path / "data.csv").read_text().splitlines()[0]
    assert len(dataset) > 0 and "novelty" not in header and "frames" in header
