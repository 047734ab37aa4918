"""Throughput of the POINT environment, four ways, and of the SUMO intersection environment, in one run.

POINT, for ``num_envs`` in {64, 256, 1024}:

(a) the raw ``mujoco.rollout`` call on the same model (physics only, no TorchRL),
(b) :class:`~torchrl_htse.envs.PointEnv` stepped with random actions,
(c) :class:`~torchrl_htse.envs.PointEnv` inside a TorchRL ``Collector`` with a small TanhNormal MLP policy,
(d) the gymnasium id ``torchrl_htse/Point-v0`` in TorchRL's ``GymEnv`` + ``Collector`` (one copy; the
    usual way to bring a gymnasium task to TorchRL), measured once.

Intersection (:class:`~torchrl_htse.envs.IntersectionEnv`, all copies in one libsumo simulation), for
``num_envs`` in {1, 16, 64}: (b) stepped with random actions (episodes reset as they end), (c) inside a
``Collector`` with the same kind of MLP policy. One SUMO simulation per process, so one env at a time.

Prints a table per section and writes ``benchmarks/results/env_throughput.json`` (POINT under ``rows``,
the intersection under ``intersection_rows``; a run of one section keeps the other's stored rows).
Each figure is the median of ``--repeats`` timings. Run: ``python benchmarks/env_throughput.py``, or
``--sections intersection`` for the intersection only.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import GymEnv
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal

from torchrl_htse.envs import IntersectionEnv, PointEnv

RESULTS = Path(__file__).parent / "results" / "env_throughput.json"


def make_policy(env) -> ProbabilisticActor:
    obs_dim = env.observation_spec["observation"].shape[-1]
    act_dim = env.action_spec.shape[-1]
    net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * act_dim, num_cells=[64, 64]), NormalParamExtractor()
    )
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=env.full_action_spec_unbatched,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
        return_log_prob=True,
    )


def median_rate(fn, frames: int, repeats: int) -> float:
    fn()  # warm-up
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        rates.append(frames / (time.perf_counter() - start))
    return statistics.median(rates)


def raw_rollout(num_envs: int, steps: int, repeats: int) -> float:
    sim = PointEnv(num_envs, seed=0).simulator
    actions = np.random.default_rng(0).uniform(-1, 1, size=(steps, num_envs, 2))

    def run():
        for a in actions:
            sim.step(a)

    return median_rate(run, steps * num_envs, repeats)


def env_random(num_envs: int, steps: int, repeats: int, env_cls=PointEnv) -> float:
    env = env_cls(num_envs, seed=0)
    actions = torch.rand(steps, num_envs, env.action_spec.shape[-1]) * 2 - 1
    state = {"td": env.reset()}

    def run():
        td = state["td"]
        for a in actions:
            td.set("action", a)
            _, td = env.step_and_maybe_reset(td)
        state["td"] = td

    rate = median_rate(run, steps * num_envs, repeats)
    env.close()
    return rate


def collector_rate(env, frames_per_batch: int, batches: int, repeats: int) -> float:
    policy = make_policy(env)
    collector = Collector(
        env,
        policy,
        frames_per_batch=frames_per_batch,
        total_frames=-1,
        auto_register_policy_transforms=False,
    )
    iterator = iter(collector)

    def run():
        for _ in range(batches):
            next(iterator)

    rate = median_rate(run, frames_per_batch * batches, repeats)
    collector.shutdown()
    env.close(raise_if_closed=False)
    return rate


def point_section(args) -> list[dict]:
    gym_rate = collector_rate(GymEnv("torchrl_htse/Point-v0"), args.gym_frames // 4, 4, args.repeats)
    rows = []
    for n in args.num_envs:
        row = {
            "num_envs": n,
            "raw_rollout": raw_rollout(n, args.steps, args.repeats),
            "env_random": env_random(n, args.steps, args.repeats),
            "env_collector": collector_rate(PointEnv(n, seed=0), n * args.steps // 4, 4, args.repeats),
            "gymenv_collector": gym_rate,
        }
        row["collector_over_raw"] = row["env_collector"] / row["raw_rollout"]
        row["collector_over_gymenv"] = row["env_collector"] / gym_rate
        rows.append(row)

    header = f"{'num_envs':>8} | {'(a) raw':>10} | {'(b) env':>10} | {'(c) collector':>13} | {'(d) GymEnv':>10} | {'c/a':>5} | {'c/d':>6}"
    print("frames/s, POINT, median of", args.repeats)
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['num_envs']:>8} | {r['raw_rollout']:>10.0f} | {r['env_random']:>10.0f} | {r['env_collector']:>13.0f} | "
            f"{r['gymenv_collector']:>10.0f} | {r['collector_over_raw']:>5.2f} | {r['collector_over_gymenv']:>6.1f}"
        )
    return rows


def intersection_section(args) -> list[dict]:
    rows = []
    for n in args.intersection_num_envs:
        steps = args.intersection_steps
        rows.append(
            {
                "num_envs": n,
                "env_random": env_random(n, steps, args.repeats, env_cls=IntersectionEnv),
                "env_collector": collector_rate(
                    IntersectionEnv(n, seed=0), max(n * steps // 4, 1), 4, args.repeats
                ),
            }
        )
    header = f"{'num_envs':>8} | {'(b) env':>10} | {'(c) collector':>13}"
    print("frames/s, intersection (one libsumo simulation), median of", args.repeats)
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r['num_envs']:>8} | {r['env_random']:>10.0f} | {r['env_collector']:>13.0f}")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--sections", nargs="+", choices=["point", "intersection"], default=["point", "intersection"]
    )
    parser.add_argument("--num-envs", type=int, nargs="+", default=[64, 256, 1024])
    parser.add_argument("--steps", type=int, default=200, help="env steps per timing")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--gym-frames", type=int, default=2000, help="frames per timing of (d)")
    parser.add_argument("--intersection-num-envs", type=int, nargs="+", default=[1, 16, 64])
    parser.add_argument(
        "--intersection-steps", type=int, default=400, help="intersection env steps per timing"
    )
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(1)  # mujoco.rollout runs its own threads; torch's would fight them
    torch.manual_seed(0)

    payload = {}
    if args.out.exists():
        try:
            payload = json.loads(args.out.read_text())
        except json.JSONDecodeError:
            payload = {}
    if "point" in args.sections:
        payload["rows"] = point_section(args)
    if "intersection" in args.sections:
        payload["intersection_rows"] = intersection_section(args)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    payload.update(
        {
            "benchmark": "env_throughput",
            "units": "frames per second",
            "torch_threads": torch.get_num_threads(),
            "machine": {
                "processor": platform.processor() or platform.machine(),
                "python": platform.python_version(),
            },
        }
    )
    args.out.write_text(json.dumps(payload, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
