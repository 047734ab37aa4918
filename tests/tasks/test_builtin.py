"""POINT, MAZE and INTERSECTION: registered with what the machinery asks, and their recipe defaults."""

from __future__ import annotations

from torchrl_htse.envs import POINT_LAYOUT
from torchrl_htse.htse import HTSEConfig
from torchrl_htse.tasks import INTERSECTION, MAZE, POINT, get_task, list_tasks


def test_the_three_tasks_are_registered_with_what_the_machinery_asks():
    assert {"point", "maze", "intersection"} <= set(list_tasks())
    assert (
        get_task("point") is POINT and get_task("maze") is MAZE and get_task("intersection") is INTERSECTION
    )
    assert (POINT.max_steps, MAZE.max_steps, INTERSECTION.max_steps) == (200, 400, 80)
    assert POINT.arena == POINT_LAYOUT.arena and POINT.route_names == ("did not pass", "above", "below")
    assert INTERSECTION.one_simulation_per_process and not POINT.one_simulation_per_process
    assert not INTERSECTION.archive_metrics and INTERSECTION.time_aligned


def test_the_point_default_is_the_one_the_recipe_had():
    """The POINT HTSE recipe's settings before tasks carried them: a move must not change a result."""
    cfg = HTSEConfig.for_task("point")
    expected = {
        "selection_interval": 50, "steps_per_iteration": 100, "iterations": 700, "eval_interval": 25,
        "checkpoint_interval": 25, "final_iterations": None, "gae_lambda": 1.0, "exploration_scale": 1.0,
        "num_agents": 10, "num_keep": 5, "envs_per_agent": 16, "window": 50, "data_frames": 640_000,
        "embedding_steps": 600, "ppo_epochs": 4, "lr": 3e-4, "theta": 0.5,
    }  # fmt: skip
    assert {k: getattr(cfg, k) for k in expected} == expected
    maze = HTSEConfig.for_task("maze")
    assert (maze.selection_interval, maze.iterations, maze.gae_lambda, maze.final_iterations) == (
        100,
        1200,
        1.0,
        0,
    )
    assert maze.elitist and maze.final_recall
    intersection = HTSEConfig.for_task("intersection")
    assert (intersection.window, intersection.exploration_scale, intersection.steps_per_iteration) == (
        30,
        0.3,
        160,
    )


def test_the_equal_tuning_picks_reach_the_baselines_configs():
    """``benchmarks/results/tuning_<env>/choice.md``'s picks are what the baseline recipes run."""
    from torchrl_htse.baselines.dvd import DvDConfig
    from torchrl_htse.baselines.qd import QDConfig

    assert DvDConfig.for_task("maze").gae_lambda == 1.0
    assert DvDConfig.for_task("intersection").gae_lambda == 1.0
    assert QDConfig.for_task("intersection").gae_lambda == 0.95
    assert QDConfig.for_task("maze").gae_lambda == 0.95 and QDConfig.for_task("point").gae_lambda == 1.0
    assert HTSEConfig.for_task("intersection").gae_lambda == 0.95, "the tasks' entries are per method"
