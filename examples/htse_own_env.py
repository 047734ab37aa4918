"""HTSE from Python on PointMaze_UMaze-v3, an environment nobody here wrote (--tiny: a smoke run)."""

import sys

import torch

from torchrl_htse.experiment import PopulationReport, RecipeRun, make_population, seed_everything
from torchrl_htse.htse import HTSEConfig, make_meta_controller, trajectory_embedding_stage
from torchrl_htse.tasks import GymTask, register_task

maze = GymTask("PointMaze_UMaze-v3", position_key="achieved_goal", success_key="success",
               gym_kwargs={"continuing_task": False, "reward_type": "dense"})  # fmt: skip
register_task(maze, "umaze", overwrite=True)  # --env umaze, get_task("umaze")
sizes = {"data_frames": 64_000, "envs_per_agent": 4, "steps_per_iteration": 100, "iterations": 100}
if "--tiny" in sys.argv:
    sizes.update(data_frames=2000, data_envs=4, embedding_steps=10, num_agents=4, num_keep=2,
                 envs_per_agent=2, iterations=4, selection_interval=2, eval_interval=2)  # fmt: skip
cfg = HTSEConfig.for_task("umaze", **sizes)  # the task's defaults, then these

run = RecipeRun(cfg, "htse")
seed_everything(cfg.seed)
torch.set_num_threads(1)
vae, z_actor = trajectory_embedding_stage(cfg, run)  # the data policy, then the embedding model
agents = [z_actor.clone_with_fixed_z(torch.zeros(cfg.z_dim)).module[0] for _ in range(cfg.num_agents)]
population = make_population(cfg, agents)
controller = make_meta_controller(cfg, z_actor, vae, population)
controller.initialize()  # z_1..z_N ~ N(0, I)
report = PopulationReport(run, cfg.task, eval_seed=cfg.seed + 1)
for iteration, batch in run.iterations(population.collector, 0):
    population.ppo.update(batch)
    population.collector.update_policy_weights_()
    if cfg.selects_after(iteration):  # keep K by DPP, mutate the rest
        before = report.snapshot(iteration, population.collector)
        report.record_selection(controller.select(iteration, before), controller.events, before)
    report.evaluate(iteration, population.collector)
report.finish(population.collector)
population.collector.shutdown()
run.close()
