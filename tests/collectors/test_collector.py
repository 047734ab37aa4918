"""PopulationCollector on POINT: [N, E, T] batches, one policy call per step, independent agents,
evaluation, replaced agents, worker processes, thread counts."""

from __future__ import annotations

import functools

import pytest
import torch
from helpers import constant_net, make_net, make_point_actor
from torchrl.collectors import BaseCollector
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import ExplorationType

from torchrl_htse._keys import AGENT
from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.envs import PointEnv

N, E = 3, 4


def make_point_env(num_envs=(N, E), seed: int = 0) -> PointEnv:
    torch.set_num_threads(1)
    return PointEnv(num_envs, seed=seed)


class TestPopulationCollector:
    def test_batch_shapes_keys_and_length(self):
        actor, _ = make_point_actor()
        collector = PopulationCollector(
            PointEnv((N, E), seed=0), actor, frames_per_batch=N * E * 6, total_frames=N * E * 18,
            eval_env=PointEnv((N, 1), seed=0),
        )  # fmt: skip
        assert isinstance(collector, BaseCollector) and len(collector) == 3
        batches = list(collector)
        collector.shutdown()
        assert len(batches) == 3
        data = batches[0]
        assert data.batch_size == (N, E, 6) and data.names[-1] == "time"
        for key in ("observation", "action", "action_log_prob", ("next", "reward"), ("next", "position")):
            assert key in data.keys(include_nested=True)
        assert data[AGENT].shape == (N, E, 6)
        assert (data[AGENT] == torch.arange(N).view(N, 1, 1)).all()
        assert data["action"].abs().max() <= 1.0
        traj_ids = data["collector", "traj_ids"][..., 0]
        assert traj_ids.unique().numel() == N * E  # one trajectory per env, none shared across agents
        # trajectories continue across batches
        torch.testing.assert_close(
            batches[1]["observation"][..., 0, :], data["next", "observation"][..., -1, :]
        )

    def test_one_policy_call_per_step(self):
        actor, _ = make_point_actor()
        collector = PopulationCollector(
            PointEnv((N, E), seed=0), actor, frames_per_batch=N * E * 7, total_frames=N * E * 7,
            eval_env=PointEnv((N, 1)),
        )  # fmt: skip
        calls = []
        actor.module[0].register_forward_hook(lambda mod, args, out: calls.append(args[0].batch_size))
        for _ in collector:
            pass
        collector.shutdown()
        assert len(calls) == 7 and all(shape == (N, E) for shape in calls)

    def test_agents_are_independent(self):
        """Changing agent 1's weights changes agent 1's data only (deterministic policy and env)."""

        def collect(actor):
            collector = PopulationCollector(
                PointEnv((N, E), seed=3), actor, frames_per_batch=N * E * 10, total_frames=N * E * 10,
                exploration_type=ExplorationType.DETERMINISTIC, eval_env=PointEnv((N, 1)),
            )  # fmt: skip
            data = next(iter(collector))
            collector.shutdown()
            return data

        actor, _ = make_point_actor(seed=1)
        first = collect(actor)
        actor.module[0].set_agent(1, constant_net(0.9))
        second = collect(actor)
        for i in (0, 2):
            torch.testing.assert_close(first[i]["next", "observation"], second[i]["next", "observation"])
            torch.testing.assert_close(first[i]["action"], second[i]["action"])
        assert not torch.allclose(first[1]["action"], second[1]["action"])

    def test_collection_is_deterministic_given_seeds(self):
        def collect():
            actor, _ = make_point_actor(seed=0)
            torch.manual_seed(5)
            collector = PopulationCollector(
                PointEnv((N, E), seed=2), actor, frames_per_batch=N * E * 8, total_frames=N * E * 8,
                eval_env=PointEnv((N, 1)),
            )  # fmt: skip
            data = next(iter(collector))
            collector.shutdown()
            return data

        a, b = collect(), collect()
        torch.testing.assert_close(a["action"], b["action"])
        torch.testing.assert_close(a["next", "observation"], b["next", "observation"])

    def test_replaced_agent_is_seen_in_next_batch(self):
        actor, nets = make_point_actor()
        collector = PopulationCollector(
            PointEnv((N, E), seed=0), actor, frames_per_batch=N * E * 5, total_frames=N * E * 10,
            eval_env=PointEnv((N, 1)),
        )  # fmt: skip
        it = iter(collector)
        next(it)
        collector.set_agent(1, constant_net(0.5))
        data = next(it)
        collector.shutdown()
        assert torch.allclose(data["loc"][1], torch.full_like(data["loc"][1], 0.5))
        for i in (0, 2):  # the others still act with their own networks
            ref = nets[i](data[i].select("observation").clone())
            torch.testing.assert_close(data["loc"][i], ref["loc"])

    def test_reset_agent_changes_only_that_agent(self):
        actor, _ = make_point_actor()
        collector = PopulationCollector(
            PointEnv((N, E), seed=0), actor, frames_per_batch=N * E, eval_env=PointEnv((N, 1))
        )
        before = [collector.get_agent(i) for i in range(N)]
        collector.reset_agent(0)
        after = [collector.get_agent(i) for i in range(N)]
        collector.shutdown()
        assert (after[0] != before[0]).any()
        for i in (1, 2):
            assert (after[i] == before[i]).all()

    def test_evaluate_is_deterministic_and_leaves_collection_alone(self):
        actor, _ = make_point_actor()
        collector = PopulationCollector(
            PointEnv((N, E), seed=0), actor, frames_per_batch=N * E * 5, total_frames=N * E * 10,
            eval_env=PointEnv((N, 2), seed=0),
        )  # fmt: skip
        it = iter(collector)
        first = next(it)
        a = collector.evaluate(30, seed=7)
        b = collector.evaluate(30, seed=7)
        second = next(it)
        collector.shutdown()
        assert a.batch_size == (N, 2, 30)
        torch.testing.assert_close(a["next", "position"], b["next", "position"])
        torch.testing.assert_close(a["action"], b["action"])
        # mean actions: the action is the deterministic output of the network, not a sample
        assert (a[AGENT] == torch.arange(N).view(N, 1, 1)).all()
        # distinct agents follow distinct trajectories
        assert not torch.allclose(a["next", "position"][0], a["next", "position"][1])
        # collection resumes where it stopped: evaluation ran on its own environment
        torch.testing.assert_close(second["observation"][..., 0, :], first["next", "observation"][..., -1, :])

    def test_evaluate_defaults_to_env_max_steps(self):
        actor, _ = make_point_actor()
        collector = PopulationCollector(make_point_env, actor, frames_per_batch=N * E)
        out = collector.evaluate()
        collector.shutdown()
        assert out.batch_size == (N, E, 200)

    def test_split_trajs_keeps_agent_dimension(self):
        actor, _ = make_point_actor()
        collector = PopulationCollector(
            PointEnv((N, 2), seed=0), actor, frames_per_batch=N * 2 * 250, total_frames=N * 2 * 250,
            split_trajs=True, eval_env=PointEnv((N, 1)),
        )  # fmt: skip
        data = next(iter(collector))
        collector.shutdown()
        mask = data["collector", "mask"]
        assert data.batch_dims == 3 and data.batch_size[0] == N
        assert mask.sum() == N * 2 * 250
        for i in range(N):
            assert (data[AGENT][i] == i).all()
            lengths = mask[i].sum(-1)
            assert (lengths[lengths > 0] <= 200).all()  # trajectories end at truncation (200 steps)

    def test_bad_input_fails_early(self):
        actor, _ = make_point_actor()
        with pytest.raises(ValueError, match="num_agents = 3"):
            PopulationCollector(PointEnv((N + 1, E)), actor, frames_per_batch=(N + 1) * E)
        with pytest.raises(ValueError, match="num_agents = 3"):
            PopulationCollector(PointEnv(N * E + 1), actor, frames_per_batch=N * E + 1)
        with pytest.raises(ValueError, match="frames_per_batch"):
            PopulationCollector(PointEnv((N, E)), actor, frames_per_batch=N * E + 1)
        with pytest.raises(ValueError, match="policy"):
            PopulationCollector(PointEnv((N, E)), make_net(), frames_per_batch=N * E)
        with pytest.raises(ValueError, match="num_workers"):
            PopulationCollector(make_point_env, actor, frames_per_batch=N * E, num_workers=0)
        with pytest.raises(ValueError, match="create_env_fn"):
            PopulationCollector(PointEnv((N, E)), actor, frames_per_batch=2 * N * E, num_workers=2)
        with pytest.raises(ValueError, match="cat_results"):
            PopulationCollector(PointEnv((N, E)), actor, frames_per_batch=N * E, cat_results=0)
        collector = PopulationCollector(PointEnv((N, E)), actor, frames_per_batch=N * E)
        with pytest.raises(ValueError, match="eval_env"):
            collector.evaluate(5)
        collector.shutdown()


# --- worker processes -----------------------------------------------------------------------------
def test_workers_join_env_dimension_and_see_replaced_agents():
    actor, nets = make_point_actor()
    collector = PopulationCollector(
        make_point_env, actor, frames_per_batch=2 * N * E * 5, total_frames=2 * N * E * 10, num_workers=2
    )
    it = iter(collector)
    first = next(it)
    assert first.batch_size == (N, 2 * E, 5)
    assert (first[AGENT] == torch.arange(N).view(N, 1, 1)).all()
    assert first["collector", "traj_ids"][..., 0].unique().numel() == N * 2 * E
    for i in range(N):  # worker data was produced by each agent's own network
        ref = nets[i](first[i].select("observation").clone())
        torch.testing.assert_close(first["loc"][i], ref["loc"])
    collector.set_agent(2, constant_net(-0.5))  # pushed to both workers
    second = next(it)
    collector.shutdown()
    assert torch.allclose(second["loc"][2], torch.full_like(second["loc"][2], -0.5))
    ref = nets[0](second[0].select("observation").clone())
    torch.testing.assert_close(second["loc"][0], ref["loc"])


def test_a_finite_collector_loop_keeps_the_callers_thread_count():
    """TorchRL raises torch's thread count when its worker processes or a ParallelEnv close; an embedding fit
    after a collector loop then ran 10-20 times slower. The caller's setting is kept."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        actor, _ = make_point_actor()
        collector = PopulationCollector(
            make_point_env(),
            actor,
            frames_per_batch=N * E * 2,
            total_frames=N * E * 4,
            eval_env=functools.partial(
                ParallelEnv, N, functools.partial(make_point_env, 1), mp_start_method="spawn"
            ),
        )
        assert len(list(collector)) == 2
        assert torch.get_num_threads() == 1, "after the loop"
        collector.evaluate(5)  # starts the ParallelEnv, which shutdown closes
        collector.shutdown()
        assert torch.get_num_threads() == 1, "after shutdown"
    finally:
        torch.set_num_threads(before)


def test_a_shut_down_collector_says_so_when_iterated():
    actor, _ = make_point_actor()
    collector = PopulationCollector(
        make_point_env(), actor, frames_per_batch=N * E, eval_env=make_point_env((N, 1))
    )
    collector.shutdown()
    with pytest.raises(RuntimeError, match="shut down"):
        next(iter(collector))
