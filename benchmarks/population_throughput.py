"""Population throughput on POINT: one batched policy call per step versus one collector per agent.

For N in {1, 5, 10, 20} agents with E = 1024 // N environments each (N * E ~ 1024), all in one run:

(a) :class:`~torchrl_htse.collectors.PopulationCollector` on ``PointEnv((N, E))`` (one vmapped
    policy call per step for the whole population),
(b) N separate TorchRL ``Collector`` s on ``PointEnv(E)``, one agent each, run one after another,
(c) ``PointEnv((N, E))`` alone, stepped with random actions (TorchRL ``rollout`` without a policy),

in frames per second (env steps times environments), and the time per PPO epoch (an update of
``--ppo-epochs`` epochs, GAE included, divided by the epochs) over ``--ppo-frames`` samples per
agent (minibatch 128) for :class:`~torchrl_htse.population.PopulationPPO` (one vectorised update)
versus a Python loop over N TorchRL ``ClipPPOLoss`` learners. Every agent has the same TanhNormal
MLP (64, 64) actor and MLP (64, 64) critic. The physics runs on ``--physics-threads`` threads
(default 1) in every case and torch on one thread, so that the three ways compare like for like.
Since (a) cannot outrun the environment alone, (c)/(b) bounds the speed-up (a)/(b).

Prints a table and writes ``benchmarks/results/population_throughput.json``. Each figure is the
best of ``--repeats`` timings after a warm-up, the ways being compared taking turns in every round
(on a shared machine, turns spread outside load over all of them alike).
Run: ``python benchmarks/population_throughput.py`` (about two minutes on two cores; ``--quick``
for a smoke run).
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import torch
import torchrl
from _timing import interleaved_best_seconds
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.envs import PointEnv
from torchrl_htse.modules import PopulationModule, make_population_actor
from torchrl_htse.population import PopulationPPO

RESULTS = Path(__file__).parent / "results" / "population_throughput.json"
TOTAL_ENVS = 1024


def make_net() -> TensorDictModule:
    net = nn.Sequential(MLP(in_features=6, out_features=4, num_cells=[64, 64]), NormalParamExtractor())
    return TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"])


def make_critic() -> ValueOperator:
    return ValueOperator(MLP(in_features=6, out_features=1, num_cells=[64, 64]), in_keys=["observation"])


def single_actor(net: TensorDictModule) -> ProbabilisticActor:
    spec = PointEnv(1).action_spec_unbatched
    return ProbabilisticActor(
        net,
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high},
        return_log_prob=True,
    )


# --- collection -----------------------------------------------------------------------------------
def population_collector(n: int, e: int, steps: int, threads: int):
    """(a) one PopulationCollector for all N agents; returns (one batch, shutdown)."""
    actor = make_population_actor([make_net() for _ in range(n)], PointEnv(1).action_spec_unbatched)
    collector = PopulationCollector(
        PointEnv((n, e), seed=0, nthread=threads),
        actor,
        frames_per_batch=n * e * steps,
        eval_env=PointEnv((n, 1)),
    )
    it = iter(collector)
    return (lambda: next(it)), collector.shutdown


def separate_collectors(n: int, e: int, steps: int, threads: int):
    """(b) N TorchRL Collectors with one agent each, run one after another."""
    collectors = [
        Collector(
            PointEnv(e, seed=i, nthread=threads),
            single_actor(make_net()),
            frames_per_batch=e * steps,
            auto_register_policy_transforms=False,
        )
        for i in range(n)
    ]
    iterators = [iter(c) for c in collectors]

    def one_round():
        for it in iterators:
            next(it)

    def shutdown():
        for c in collectors:
            c.shutdown()

    return one_round, shutdown


def env_random(n: int, e: int, steps: int, threads: int):
    """(c) the environment alone, random actions."""
    env = PointEnv((n, e), seed=0, nthread=threads)
    return (lambda: env.rollout(steps, break_when_any_done=False)), env.close


# --- PPO update -------------------------------------------------------------------------------------
def ppo_batch(n: int, frames: int, threads: int):
    """A collected POINT batch [n, 8, frames // 8] from random initial policies."""
    actor = make_population_actor([make_net() for _ in range(n)], PointEnv(1).action_spec_unbatched)
    collector = PopulationCollector(
        PointEnv((n, 8), seed=0, nthread=threads),
        actor,
        frames_per_batch=n * frames,
        eval_env=PointEnv((n, 1)),
    )
    data = next(iter(collector))
    collector.shutdown()
    data.names = None
    return data.exclude("loc", "scale")


def ppo_vectorised(data, n: int, epochs: int):
    """One PopulationPPO update of ``epochs`` epochs (GAE included) for all agents."""
    actor = make_population_actor([make_net() for _ in range(n)], PointEnv(1).action_spec_unbatched)
    critic = PopulationModule([make_critic() for _ in range(n)])
    ppo = PopulationPPO(actor, critic, num_epochs=epochs, minibatch_size=128)
    return lambda: ppo.update(data.clone())


def ppo_loop(data, n: int, epochs: int):
    """``epochs`` epochs of N separate ClipPPOLoss learners (GAE included), looping over agents."""
    learners = []
    for _ in range(n):
        actor, critic = single_actor(make_net()), make_critic()
        loss = ClipPPOLoss(
            actor, critic, clip_epsilon=0.2, entropy_bonus=False, critic_coeff=0.5, loss_critic_type="l2",
            normalize_advantage=True,
        )  # fmt: skip
        gae = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False)
        learners.append((loss, gae, torch.optim.Adam(loss.parameters(), lr=3e-4)))

    def update():
        flats = []
        for i, (_, gae, _) in enumerate(learners):
            agent_data = data[i].clone()
            with torch.no_grad():
                gae(agent_data)
            flats.append(agent_data.reshape(-1))
        for _ in range(epochs):
            perm = torch.randperm(flats[0].batch_size[0])
            for idx in perm.split(128):
                for (loss, _, optim), flat in zip(learners, flats):
                    out = loss(flat[idx])
                    total = out["loss_objective"] + out["loss_critic"]
                    optim.zero_grad()
                    total.backward()
                    torch.nn.utils.clip_grad_norm_(list(loss.parameters()), 0.5)
                    optim.step()

    return update


# --- main -------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[1, 5, 10, 20], help="population sizes N")
    parser.add_argument("--steps", type=int, default=50, help="env steps per collected batch")
    parser.add_argument("--repeats", type=int, default=5, help="timed rounds per figure (best of)")
    parser.add_argument("--ppo-frames", type=int, default=1024, help="samples per agent in the PPO batch")
    parser.add_argument("--total-envs", type=int, default=TOTAL_ENVS, help="N * E, approximately")
    parser.add_argument("--ppo-epochs", type=int, default=4, help="epochs per timed PPO update")
    parser.add_argument(
        "--physics-threads",
        type=int,
        default=1,
        help="mujoco threads per env; 0: each env's default (all cores from 256 copies, else 1)",
    )
    parser.add_argument("--output", type=Path, default=RESULTS, help="where to write the JSON results")
    parser.add_argument("--quick", action="store_true", help="tiny smoke run (N in {1, 2}, 64 envs)")
    args = parser.parse_args(argv)
    if args.quick:
        args.agents, args.steps, args.repeats, args.ppo_frames, args.total_envs = [1, 2], 5, 1, 256, 64
        args.ppo_epochs = 1
    if args.physics_threads == 0:
        args.physics_threads = None
    torch.set_num_threads(1)
    torch.manual_seed(0)

    rows = []
    for n in args.agents:
        e = args.total_envs // n
        frames = n * e * args.steps
        (a, stop_a), (b, stop_b), (c, stop_c) = (
            population_collector(n, e, args.steps, args.physics_threads),
            separate_collectors(n, e, args.steps, args.physics_threads),
            env_random(n, e, args.steps, args.physics_threads),
        )
        collect = interleaved_best_seconds({"a": a, "b": b, "c": c}, args.repeats)
        for stop in (stop_a, stop_b, stop_c):
            stop()
        data = ppo_batch(n, args.ppo_frames, args.physics_threads)
        ppo = interleaved_best_seconds(
            {"vec": ppo_vectorised(data, n, args.ppo_epochs), "loop": ppo_loop(data, n, args.ppo_epochs)},
            args.repeats,
        )
        row = {
            "num_agents": n,
            "envs_per_agent": e,
            "population_collector": frames / collect["a"],
            "separate_collectors": frames / collect["b"],
            "env_random": frames / collect["c"],
            "ppo_epoch_vectorised_s": ppo["vec"] / args.ppo_epochs,
            "ppo_epoch_loop_s": ppo["loop"] / args.ppo_epochs,
        }
        row["collector_over_separate"] = row["population_collector"] / row["separate_collectors"]
        row["collector_over_env"] = row["population_collector"] / row["env_random"]
        # (a) cannot beat the env alone, so (c)/(b) bounds the speed-up (a)/(b) on this env
        row["env_over_separate"] = row["env_random"] / row["separate_collectors"]
        row["ppo_loop_over_vectorised"] = row["ppo_epoch_loop_s"] / row["ppo_epoch_vectorised_s"]
        rows.append(row)
        print_row(row, header=len(rows) == 1)

    results = {
        "benchmark": "population_throughput",
        "units": {"collection": "frames per second", "ppo": "seconds per epoch"},
        "config": {
            "steps_per_batch": args.steps,
            "repeats": args.repeats,
            "statistic": "best of repeats, interleaved",
            "ppo_frames_per_agent": args.ppo_frames,
            "ppo_minibatch": 128,
            "ppo_epochs_per_update": args.ppo_epochs,
            "policy": "TanhNormal MLP(64, 64); critic MLP(64, 64)",
            "torch_threads": 1,
            "physics_threads": args.physics_threads if args.physics_threads else "env default",
        },
        "machine": {
            "processor": platform.machine(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "torchrl": torchrl.__version__,
        },
        "rows": rows,
    }
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(results, indent=2) + "\n")
    return results


def print_row(row: dict, header: bool) -> None:
    if header:
        print(
            f"{'N':>3} {'E':>5} | {'(a) pop fps':>11} {'(b) sep fps':>11} {'(c) env fps':>11} | "
            f"{'a/b':>5} {'a/c':>5} {'c/b':>5} | {'PPO vec s':>9} {'PPO loop s':>10} {'loop/vec':>8}"
        )
    print(
        f"{row['num_agents']:>3} {row['envs_per_agent']:>5} | {row['population_collector']:>11.0f} "
        f"{row['separate_collectors']:>11.0f} {row['env_random']:>11.0f} | {row['collector_over_separate']:>5.2f} "
        f"{row['collector_over_env']:>5.2f} {row['env_over_separate']:>5.2f} | {row['ppo_epoch_vectorised_s']:>9.3f} {row['ppo_epoch_loop_s']:>10.3f} "
        f"{row['ppo_loop_over_vectorised']:>8.2f}",
        flush=True,
    )


if __name__ == "__main__":
    main()
