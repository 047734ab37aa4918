"""The intersection as a Task: its env (in a worker process too), grading, report figures.

SUMO is started only where a test needs it, and closed; the autouse fixture checks that no simulation
is left running in this process."""

from __future__ import annotations

import json
from types import SimpleNamespace

import libsumo
import pytest
import torch
from tensordict import TensorDict

from torchrl_htse.envs import INTERSECTION_STYLES, CrossingTraffic, IntersectionEnv, scripted_rollout
from torchrl_htse.experiment import PopulationReport, RecipeRun, grade_rollout, make_population
from torchrl_htse.htse import HTSEConfig
from torchrl_htse.tasks import INTERSECTION, INTERSECTION_SETTINGS, get_task, list_tasks

ARENA_METRICS = ("coverage", "qd_score", "normalized_qd_score")


def grade(rollout: TensorDict):
    return grade_rollout(rollout, INTERSECTION)


LATE = CrossingTraffic(cars=2, first_arrival=(6.5, 9.0))  # always safe to rush ahead of it


#: two cars in the junction just when a blind rush gets there (as many cars as LATE, so rollouts stack)
ON_TIME = CrossingTraffic(cars=2, first_arrival=(4.8, 5.0), headway=(0.6, 0.8))


pytestmark = pytest.mark.usefixtures("sumo_is_released")


def as_evaluation(td: TensorDict) -> TensorDict:
    """A scripted rollout ``[N, T]`` laid out as PopulationCollector.evaluate returns it: ``[N, 1, T]`` with a mask."""
    done = td["next", "done"].squeeze(-1).long()
    td.set(("collector", "mask"), (done.cumsum(-1) - done) == 0)
    return td[:, None]


def cat_evaluations(*tds: TensorDict) -> TensorDict:
    """Evaluation rollouts ``[n_i, 1, T_i]`` joined along agents, the shorter ones padded with their last step (masked)."""
    t = max(td.shape[-1] for td in tds)
    padded = []
    for td in tds:
        steps = td.shape[-1]
        td = torch.cat([td, td[..., -1:].expand(*td.shape[:-1], t - steps)], -1) if steps < t else td.clone()
        td["collector", "mask"][..., steps:] = False
        padded.append(td)
    return torch.cat(padded, 0)


def scripted(driver: str, traffic: CrossingTraffic, n: int = 3, seed: int = 0) -> TensorDict:
    with IntersectionEnv(
        n, traffic=traffic, seed=seed, frame_skip=INTERSECTION_SETTINGS["frame_skip"]
    ) as env:
        return as_evaluation(scripted_rollout(env, driver))


def test_config_knows_the_intersection_and_its_task_sets_window_30():
    assert "intersection" in list_tasks() and get_task("intersection") is INTERSECTION
    cfg = HTSEConfig(env="intersection")
    cfg.validate()
    assert cfg.window == 50, "the config's own default stays POINT/MAZE's"
    assert HTSEConfig.for_task("intersection").window == 30, "the task's defaults set the paper's T = 30"


def test_intersection_task_env_in_process_and_in_a_worker_give_the_same_episodes():
    env = INTERSECTION.build((2, 1), seed=3)
    assert isinstance(env, IntersectionEnv) and env.dt == pytest.approx(0.3) and env.max_steps == 80
    assert INTERSECTION.max_steps == 80 and INTERSECTION.one_simulation_per_process
    assert not env.started, "SUMO starts at the first reset, not when the env is built"
    worker = INTERSECTION.build((2, 1), seed=3, in_worker=True)
    try:
        assert worker.batch_size == torch.Size([2, 1])
        there = worker.rollout(10, lambda td: td.set("action", torch.ones(2, 1, 1)))
        assert not libsumo.isLoaded(), "the worker's simulation is not this process's"
        here = env.rollout(10, lambda td: td.set("action", torch.ones(2, 1, 1)))  # so this one can start here
        torch.testing.assert_close(here["next", "traffic_position"], there["next", "traffic_position"])
        torch.testing.assert_close(here["next", "position"], there["next", "position"])
    finally:
        env.close()
        worker.close()
    with pytest.raises(ValueError, match="registered task"):
        get_task("highway")


def test_worker_env_plays_one_episode_per_copy_when_copies_end_at_different_times():
    """The collector's evaluation: break_when_all_done steps only unfinished copies (a partial step)."""

    def policy(td):  # copy 0 rushes (ends early), copy 1 stands still until truncation
        return td.set("action", torch.tensor([[[1.0]], [[-1.0]]]))

    env = INTERSECTION.build((2, 1), seed=0)
    worker = INTERSECTION.build((2, 1), seed=0, in_worker=True)
    try:
        there = worker.rollout(80, policy, break_when_all_done=True, auto_reset=True)
        here = env.rollout(80, policy, break_when_all_done=True, auto_reset=True)
    finally:
        worker.close()
        env.close()
    done = there["next", "done"].squeeze(-1)
    assert there.shape == here.shape == torch.Size([2, 1, 80]) and done[0, 0].any() and done[1, 0, -1]
    first = int(done[0, 0].nonzero()[0])
    assert first < 79, "copy 0 finished while copy 1 went on"
    torch.testing.assert_close(
        there["next", "position"][:, :, : first + 1], here["next", "position"][:, :, : first + 1]
    )


def test_rush_ahead_of_late_traffic_succeeds():
    ev = grade(scripted("rush", LATE))
    assert [ev.route_names[c] for c in ev.route_classes.tolist()] == ["rush"] * 3
    assert ev.reached_goal.all() and ev.task == "intersection"
    m = ev.metrics
    assert m["success_rate"] == 1.0 and m["collision_rate"] == 0.0
    assert m["routes"] == m["routes_successful"] == 1 and m["style_rush"] == 3 and m["style_wait"] == 0
    assert not set(ARENA_METRICS) & set(m), "no arena on the intersection: no grid coverage or QD-score"
    assert (ev.returns < 0).all() and m["median_return"] == ev.returns.median().item()


def test_blind_rush_into_dense_traffic_is_a_collision_not_a_success():
    td = scripted("rush", CrossingTraffic.dense())
    assert td["next", "terminated"].any(), "a collision terminates the episode"
    ev = grade(td)
    assert ev.route_classes.tolist() == [INTERSECTION_STYLES.index("collision")] * 3
    assert not ev.reached_goal.any()
    assert ev.metrics["collision_rate"] == 1.0 and ev.metrics["success_rate"] == 0.0
    assert ev.metrics["routes_successful"] == 0


def test_waiting_is_graded_wait_and_differs_from_rushing_in_time():
    wait = scripted("wait", CrossingTraffic(cars=2, first_arrival=(5.0, 9.0)))
    ev = grade(wait)
    assert ev.metrics["style_wait"] == 3 and ev.metrics["success_rate"] == 1.0
    # one rusher and one waiter: the same path, at different times, count as two trajectories
    mixed = grade(cat_evaluations(scripted("rush", LATE, n=1), wait[:1]))
    assert mixed.metrics["routes"] == 2 and mixed.metrics["vendi_score"] > 1.2


def test_report_draws_the_intersection_figures(tmp_path):
    rollout = cat_evaluations(scripted("rush", LATE, n=2), scripted("rush", ON_TIME, n=2))
    population = torch.nn.Linear(2, 2)  # the agents the report keeps with the evaluation
    collector = SimpleNamespace(evaluate=lambda seed: rollout, eval_env=None, population=population)
    run = RecipeRun(HTSEConfig(env="intersection", runs=tmp_path, progress=False), "htse")
    assert run.path.name.startswith("htse_intersection-")
    report = PopulationReport(run, INTERSECTION, eval_seed=1)
    report.evaluate(10, collector, force=True)
    summary = report.finish(collector)
    figures = {p.name for p in (run.path / "figures").iterdir()}
    assert figures == {
        "reward_curves.png",
        "speeds.png",
        "style_rush.png",
        "style_collision.png",
        "timeline.png",
    }
    assert summary["routes"] == ["rush", "rush", "collision", "collision"]
    assert summary["final"]["collision_rate"] == 0.5
    assert json.loads((run.path / "summary.json").read_text())["final"]["style_rush"] == 2
    kept = torch.load(run.path / "checkpoints" / "agents" / "000010.pt", weights_only=False)
    assert kept["iteration"] == 10 and torch.equal(kept["policy"]["weight"], population.weight)


def test_a_populations_shutdown_releases_its_sumo_simulation():
    """libsumo runs one simulation per process: a population shut down must leave room for the next one."""
    for num_agents in (2, 3):
        cfg = HTSEConfig.for_task(
            "intersection", num_agents=num_agents, envs_per_agent=2, steps_per_iteration=20
        )
        population = make_population(cfg)
        batch = next(iter(population.collector))
        assert batch.batch_size[:2] == (num_agents, 2)
        population.collector.shutdown()
    import libsumo

    assert not libsumo.isLoaded()
