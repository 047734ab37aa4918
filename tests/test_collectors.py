"""PopulationModule and PopulationCollector: shapes, independence, per-agent operations, workers."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import BaseCollector
from torchrl.envs import GymEnv, ParallelEnv, SerialEnv
from torchrl.envs.utils import ExplorationType
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from torchrl_htse._keys import AGENT
from torchrl_htse.collectors import PopulationCollector, as_population_env
from torchrl_htse.envs import PointEnv
from torchrl_htse.modules import PopulationModule, make_population_actor

N, E = 3, 4


# --- top-level factories (worker processes start with spawn and pickle them by reference) ---------
def make_net(obs_dim: int = 6, act_dim: int = 2) -> TensorDictModule:
    mlp = nn.Sequential(nn.Linear(obs_dim, 16), nn.Tanh(), nn.Linear(16, 2 * act_dim), NormalParamExtractor())
    return TensorDictModule(mlp, ["observation"], ["loc", "scale"])


def make_point_env(num_envs=(N, E), seed: int = 0) -> PointEnv:
    torch.set_num_threads(1)
    return PointEnv(num_envs, seed=seed)


def make_pendulum() -> GymEnv:
    return GymEnv("Pendulum-v1")


def make_short_pendulum(max_steps: int):
    """Pendulum cut at ``max_steps``: envs with different limits reset at different steps (partial resets)."""
    from torchrl.envs import StepCounter, TransformedEnv

    return TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(max_steps))


def make_actor(num_agents: int = N, seed: int = 0):
    """A population actor for POINT and the networks it was built from (same initial weights)."""
    torch.manual_seed(seed)
    nets = [make_net() for _ in range(num_agents)]
    return make_population_actor(nets, PointEnv(1).action_spec_unbatched), nets


def constant_net(value: float) -> TensorDictModule:
    """A loc/scale network whose loc is ``value`` everywhere (zero weights)."""
    net = make_net()
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.module[2].bias[:2] = value
    return net


# --- PopulationModule -------------------------------------------------------------------------
class TestPopulationModule:
    def test_matches_standalone_modules(self):
        torch.manual_seed(0)
        nets = [make_net() for _ in range(N)]
        population = PopulationModule(nets)
        for shape in ([N, E], [N, E, 5]):
            td = TensorDict(observation=torch.randn(*shape, 6), batch_size=shape)
            population(td)
            for i in range(N):
                ref = nets[i](td[i].select("observation").clone())
                torch.testing.assert_close(td["loc"][i], ref["loc"])
                torch.testing.assert_close(td["scale"][i], ref["scale"])

    def test_single_agent_matches_its_module_and_gets_gradients(self):
        net = make_net()
        population = PopulationModule([net])
        td = TensorDict(observation=torch.randn(1, E, 6), batch_size=[1, E])
        population(td)
        torch.testing.assert_close(td["loc"][0], net(td[0].select("observation").clone())["loc"])
        td["loc"].sum().backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in population.parameters())

    def test_only_stacked_parameters_are_registered(self):
        population = PopulationModule([make_net() for _ in range(N)])
        params = list(population.parameters())
        assert params and all(p.shape[0] == N for p in params)
        assert sum(p.numel() for p in params) == N * sum(p.numel() for p in make_net().parameters())

    def test_gradient_of_one_agent_stays_in_its_slice(self):
        population = PopulationModule([make_net() for _ in range(N)])
        td = TensorDict(observation=torch.randn(N, E, 6), batch_size=[N, E])
        population(td)["loc"][1].sum().backward()
        for p in population.parameters():
            assert p.grad[1].abs().sum() > 0
            assert p.grad[0].abs().sum() == 0 and p.grad[2].abs().sum() == 0

    def test_set_get_reset_agent(self):
        population = PopulationModule([make_net() for _ in range(N)])
        before = population.params.data.clone()
        replacement = constant_net(0.25)
        population.set_agent(1, replacement)
        after = population.params.data.clone()
        assert (after[0] == before[0]).all() and (after[2] == before[2]).all()
        torch.testing.assert_close(population.get_agent(1), TensorDict.from_module(replacement).data)
        # get_agent returns a copy
        population.get_agent(1).apply_(lambda x: x.fill_(7.0))
        assert not (population.params.data[1] == 7.0).any()
        # agent_module is a standalone module with agent 1's weights
        standalone = population.agent_module(1)
        obs = TensorDict(observation=torch.randn(E, 6), batch_size=[E])
        assert torch.allclose(standalone(obs)["loc"], torch.full((E, 2), 0.25))
        population.reset_agent(1)
        reset = population.params.data
        assert (reset[1] != after[1]).any()
        assert (reset[0] == before[0]).all() and (reset[2] == before[2]).all()

    def test_reset_agent_keeps_buffers(self):
        nets = [make_net() for _ in range(N)]
        for i, net in enumerate(nets):  # a per-agent buffer, like a fixed latent z
            net.module.register_buffer("z", torch.full((2,), float(i)))
        population = PopulationModule(nets)
        before = population.params.data.clone()
        population.reset_agent(2)
        assert (population.params.data[2]["module", "z"] == 2.0).all()
        assert (
            population.params.data[2]["module", "0", "weight"] != before[2]["module", "0", "weight"]
        ).any()

    def test_set_agent_accepts_a_module_containing_the_network(self):
        actor, _ = make_actor()
        single, _ = make_actor(num_agents=1)
        inner = single.module[0].agent_module(0)
        # a single-agent ProbabilisticActor around the same network architecture
        single_actor = ProbabilisticActor(inner, ["loc", "scale"], distribution_class=TanhNormal)
        population = actor.module[0]
        population.set_agent(2, single_actor)
        torch.testing.assert_close(population.get_agent(2), TensorDict.from_module(inner).data)

    def test_bad_input_fails_early(self):
        population = PopulationModule([make_net() for _ in range(N)])
        with pytest.raises(ValueError, match="num_agents=3"):
            population(TensorDict(observation=torch.randn(N + 1, 6), batch_size=[N + 1]))
        with pytest.raises(ValueError, match="agent"):
            population.get_agent(N)
        with pytest.raises(ValueError, match="source"):
            population.set_agent(0, nn.Linear(6, 3))
        with pytest.raises(ValueError, match="modules"):
            PopulationModule([])
        with pytest.raises(ValueError, match=r"modules\[1\]"):
            PopulationModule([make_net(), make_net(obs_dim=5)])
        with pytest.raises(ValueError, match="num_agents"):
            PopulationModule.from_factory(make_net, 0)


# --- PopulationCollector on POINT ---------------------------------------------------------------
class TestPopulationCollector:
    def test_batch_shapes_keys_and_length(self):
        actor, _ = make_actor()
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
        actor, _ = make_actor()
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

        actor, _ = make_actor(seed=1)
        first = collect(actor)
        actor.module[0].set_agent(1, constant_net(0.9))
        second = collect(actor)
        for i in (0, 2):
            torch.testing.assert_close(first[i]["next", "observation"], second[i]["next", "observation"])
            torch.testing.assert_close(first[i]["action"], second[i]["action"])
        assert not torch.allclose(first[1]["action"], second[1]["action"])

    def test_collection_is_deterministic_given_seeds(self):
        def collect():
            actor, _ = make_actor(seed=0)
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
        actor, nets = make_actor()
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
        actor, _ = make_actor()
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
        actor, _ = make_actor()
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
        actor, _ = make_actor()
        collector = PopulationCollector(make_point_env, actor, frames_per_batch=N * E)
        out = collector.evaluate()
        collector.shutdown()
        assert out.batch_size == (N, E, 200)

    def test_split_trajs_keeps_agent_dimension(self):
        actor, _ = make_actor()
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
        actor, _ = make_actor()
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


def test_flat_env_batch_is_laid_out_agent_major():
    """PointEnv(N * E) gives the same data as PointEnv((N, E)): env i * E + j is agent i's env j."""

    def collect(env):
        actor, _ = make_actor(seed=0)
        collector = PopulationCollector(
            env, actor, frames_per_batch=N * E * 6, exploration_type=ExplorationType.DETERMINISTIC
        )
        data = next(iter(collector))
        collector.shutdown()
        return data

    flat, shaped = collect(PointEnv(N * E, seed=4)), collect(PointEnv((N, E), seed=4))
    assert flat.batch_size == shaped.batch_size == (N, E, 6)
    torch.testing.assert_close(flat["next", "observation"], shaped["next", "observation"])
    assert as_population_env(PointEnv((N, E)), N).batch_size == (N, E)


@pytest.mark.parametrize("batched", ["serial", "parallel"])
def test_flat_batched_env_lays_out_through_many_partial_resets(batched):
    """A flat [N * E] SerialEnv / ParallelEnv reshaped to [N, E] survives auto-resets of some of its envs."""
    limits = [2, 3, 4, 5]  # env k ends its episodes every limits[k] steps
    factories = [functools.partial(make_short_pendulum, m) for m in limits]
    env = (
        SerialEnv(4, factories) if batched == "serial" else ParallelEnv(4, factories, mp_start_method="spawn")
    )
    actor = make_population_actor([make_net(3, 1) for _ in range(2)], make_pendulum().action_spec_unbatched)
    collector = PopulationCollector(env, actor, frames_per_batch=4 * 6, total_frames=4 * 6 * 3)
    batches = list(collector)
    collector.shutdown()
    assert [b.batch_size for b in batches] == [torch.Size([2, 2, 6])] * 3
    steps = torch.cat([b["step_count"].squeeze(-1) for b in batches], -1).reshape(4, -1)  # [N * E, T]
    for k, limit in enumerate(limits):
        expected = torch.arange(steps.shape[-1]) % limit  # 18 steps: several episodes of each env
        assert steps[k].tolist() == expected.tolist(), f"env {k} (episodes of {limit} steps)"


# --- other environments -------------------------------------------------------------------------
def test_serial_env_of_gym_pendulum_gives_one_env_per_agent():
    env = SerialEnv(N, make_pendulum)
    actor = make_population_actor([make_net(3, 1) for _ in range(N)], env.action_spec_unbatched)
    collector = PopulationCollector(env, actor, frames_per_batch=N * 10, total_frames=N * 10)
    data = next(iter(collector))
    collector.shutdown()
    assert data.batch_size == (N, 1, 10)
    assert data["action"].abs().max() <= 2.0  # Pendulum's torque bounds, read from the spec


def test_nested_serial_env_of_mocks_gives_agent_by_env_batch():
    env = SerialEnv(N, functools.partial(SerialEnv, 2, ContinuousActionVecMockEnv))
    assert env.batch_size == (N, 2)
    actor = make_population_actor([make_net(7, 7) for _ in range(N)], env.action_spec_unbatched)
    collector = PopulationCollector(env, actor, frames_per_batch=N * 2 * 4, total_frames=N * 2 * 8)
    shapes = [data.batch_size for data in collector]
    collector.shutdown()
    assert shapes == [torch.Size([N, 2, 4])] * 2


def test_parallel_env_of_gym_pendulum():
    env = ParallelEnv(2, make_pendulum, mp_start_method="spawn")
    actor = make_population_actor([make_net(3, 1) for _ in range(2)], env.action_spec_unbatched)
    collector = PopulationCollector(env, actor, frames_per_batch=2 * 5, total_frames=2 * 5)
    data = next(iter(collector))
    collector.shutdown()  # closes the environment it was given, as TorchRL's collectors do
    assert env.is_closed
    assert data.batch_size == (2, 1, 5)


# --- worker processes -----------------------------------------------------------------------------
def test_workers_join_env_dimension_and_see_replaced_agents():
    actor, nets = make_actor()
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


def test_throughput_benchmark_smoke_run(tmp_path):
    """The benchmark script runs end to end and writes its JSON (tiny sizes)."""
    script = Path(__file__).parents[1] / "benchmarks" / "population_throughput.py"
    output = tmp_path / "population_throughput.json"
    subprocess.run([sys.executable, str(script), "--quick", "--output", str(output)], check=True, timeout=300)
    rows = json.loads(output.read_text())["rows"]
    assert [row["num_agents"] for row in rows] == [1, 2]
    assert all(row["population_collector"] > 0 and row["ppo_epoch_vectorised_s"] > 0 for row in rows)


def test_a_finite_collector_loop_keeps_the_callers_thread_count():
    """TorchRL raises torch's thread count when its worker processes or a ParallelEnv close; an embedding fit
    after a collector loop then ran 10-20 times slower. The caller's setting is kept."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        actor, _ = make_actor()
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
    actor, _ = make_actor()
    collector = PopulationCollector(
        make_point_env(), actor, frames_per_batch=N * E, eval_env=make_point_env((N, 1))
    )
    collector.shutdown()
    with pytest.raises(RuntimeError, match="shut down"):
        next(iter(collector))
