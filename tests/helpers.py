"""Helpers shared by several test files (imported as ``from helpers import ...``; tests/ is on sys.path)."""

from __future__ import annotations

import collections
import csv
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase
from torch import nn
from torchrl.modules import ValueOperator

from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.envs import INTERSECTION_STYLES, PointEnv, intersection_style_class
from torchrl_htse.experiment import Evaluation, grade_rollout
from torchrl_htse.modules import make_population_actor
from torchrl_htse.tasks import POINT

#: the repository root (recipes/, benchmarks/, examples/, docs/)
ROOT = Path(__file__).resolve().parents[1]

#: the population budget of the tiny comparison: 4 agents x 2 envs x 40 steps x 2 iterations, a checkpoint at the
#: start of PPO and at its end
TINY_BUDGET = [
    "--num-agents", "4", "--envs-per-agent", "2", "--steps-per-iteration", "40", "--iterations", "2",
    "--eval-interval", "1", "--checkpoint-interval", "2",
]  # fmt: skip
#: the tiny comparison's flags: the budget, and HTSE-only flags (data policy, embedding model, selection) that
#: go to HTSE's runs only
TINY_COMPARISON = [
    *TINY_BUDGET,
    "--data-frames", "3200", "--data-envs", "16", "--embedding-steps", "5", "--embedding-hidden", "16",
    "--num-keep", "2", "--selection-interval", "2",
]  # fmt: skip
#: the methods the tiny comparison runs; HTSE-paper is the HTSE recipe with four flags (tests/comparison/test_runs.py)
TINY_METHODS = ("--methods", "HTSE", "DvD-PPO", "QD-PPO")


def load_recipe(name: str) -> ModuleType:
    """``recipes/<name>.py`` as a module (its ``Config`` and ``main``), to run a recipe in this process."""
    spec = importlib.util.spec_from_file_location(f"recipe_{name}", ROOT / "recipes" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def eval_returns(run_dir: Path, iteration: int) -> list[float]:
    """Every agent's return in the row of ``iteration`` of a run's ``eval.csv``."""
    with open(run_dir / "eval.csv", newline="") as f:
        row = next(r for r in csv.DictReader(f) if int(float(r["iteration"])) == iteration)
    columns = sorted(
        (c for c in row if c.startswith("eval/return_agent")),
        key=lambda c: int(c.removeprefix("eval/return_agent")),
    )
    return [float(row[c]) for c in columns]


# -- small networks and populations ------------------------------------------------------------------------
#: a population small enough for a test: 4 agents, 2 envs each, one short PPO epoch
SMALL_POPULATION = {
    "num_agents": 4,
    "envs_per_agent": 2,
    "steps_per_iteration": 16,
    "minibatch_size": 16,
    "ppo_epochs": 1,
}


def make_net(obs_dim: int = 6, act_dim: int = 2) -> TensorDictModule:
    """A small ``observation -> (loc, scale)`` actor network (POINT's dimensions by default).

    Top-level, so worker processes started with spawn can unpickle it by reference.
    """
    mlp = nn.Sequential(nn.Linear(obs_dim, 16), nn.Tanh(), nn.Linear(16, 2 * act_dim), NormalParamExtractor())
    return TensorDictModule(mlp, ["observation"], ["loc", "scale"])


def make_critic(obs_dim: int = 6) -> ValueOperator:
    """A small ``observation -> state_value`` critic."""
    return ValueOperator(nn.Sequential(nn.Linear(obs_dim, 16), nn.Tanh(), nn.Linear(16, 1)), ["observation"])


def make_point_actor(num_agents: int = 3, seed: int = 0):
    """A population actor for POINT and the networks it was built from (same initial weights)."""
    from torchrl_htse.modules import make_population_actor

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


def collect_point_batch(actor: TensorDictModuleBase, num_agents: int, envs: int, steps: int) -> TensorDict:
    """One collected POINT batch ``[num_agents, envs, steps]`` from ``actor`` (loc/scale dropped)."""
    torch.manual_seed(0)
    collector = PopulationCollector(
        PointEnv((num_agents, envs), seed=0),
        actor,
        frames_per_batch=num_agents * envs * steps,
        total_frames=num_agents * envs * steps,
        eval_env=PointEnv((num_agents, 1)),
    )
    data = next(iter(collector))
    collector.shutdown()
    data.names = None
    return data.exclude("loc", "scale")


def make_recipe_ppo(seed: int = 0, *, num_agents: int = 3, nets=None, **kwargs):
    """A PopulationPPO on POINT as the recipes build it (MLP (64, 64) actors and critics, TanhNormal)."""
    from torchrl_htse.experiment import PopulationConfig, make_critics, make_policy_nets
    from torchrl_htse.modules import make_population_actor
    from torchrl_htse.population import PopulationPPO

    torch.manual_seed(seed)
    nets = make_policy_nets(PopulationConfig(num_agents=num_agents)) if nets is None else nets
    actor = make_population_actor(nets, PointEnv(1).action_spec_unbatched)
    critics = make_critics(num_agents, 6)
    return PopulationPPO(actor, critics, generator=torch.Generator().manual_seed(seed), **kwargs)


def grads(params: list[torch.Tensor]) -> list[torch.Tensor]:
    """The gradients of ``params``, which are cleared."""
    out = [p.grad.clone() for p in params]
    for p in params:
        p.grad = None
    return out


def clip_ppo_grads(ppo, minibatch: TensorDict) -> list[torch.Tensor]:
    """Gradients of the summed per-agent ClipPPOLoss (objective + value loss) on one minibatch ``[N, B]``."""
    n = minibatch.shape[0]
    out = ppo.loss_module(minibatch)
    loss = sum(v.reshape(n, -1).mean(-1) for k, v in out.items() if k.startswith("loss_")).sum()
    loss.backward()
    return grads(ppo._params)


def tied_values(generator: torch.Generator, shape: tuple[int, ...], levels: int) -> torch.Tensor:
    """Values on a grid of ``levels`` steps: many exact ties, as equal returns or equal final positions give."""
    return torch.randint(levels, shape, generator=generator).float() / levels


def episodes_rollout(done_steps: dict[int, list[int]], rows: int = 2, length: int = 20) -> TensorDict:
    """A rollout ``[rows, length]`` whose entries count the steps, done at ``done_steps[row]`` (episode ends)."""
    from torchrl_htse import _keys

    done = torch.zeros(rows, length, 1, dtype=torch.bool)
    for row, steps in done_steps.items():
        done[row, steps] = True
    step = torch.arange(float(rows * length)).reshape(rows, length, 1)
    return TensorDict(
        {
            _keys.OBSERVATION: step.expand(rows, length, 6).clone(),
            _keys.POSITION: step.expand(rows, length, 2).clone(),
            _keys.ACTION: torch.zeros(rows, length, 2),
            ("next", "done"): done,
            ("next", "reward"): torch.zeros(rows, length, 1),
        },
        batch_size=[rows, length],
    )


# -- DPP kernels -------------------------------------------------------------------------------------------
F64 = torch.float64


def random_kernel(n: int, rank: int | None = None, *, seed: int, dtype: torch.dtype = F64) -> torch.Tensor:
    """A random PSD kernel of the given rank, with diagonal entries spread over two decades."""
    g = torch.Generator().manual_seed(seed)
    factor = torch.randn(n, n if rank is None else rank, generator=g, dtype=F64)
    factor = factor * torch.exp(torch.randn(n, 1, generator=g, dtype=F64))
    kernel = factor @ factor.T
    return ((kernel + kernel.T) / 2).to(dtype)


def random_set(n: int, d: int, *, seed: int, dtype: torch.dtype = F64) -> tuple[torch.Tensor, torch.Tensor]:
    """Random qualities ``[n]`` and embeddings ``[n, d]``."""
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, generator=g, dtype=dtype), torch.randn(n, d, generator=g, dtype=dtype)


def sub_log_det(kernel: torch.Tensor, index: torch.Tensor | list[int]) -> float:
    """log det of the submatrix of ``kernel`` on ``index``."""
    index = torch.as_tensor(index)
    return torch.logdet(kernel[index][:, index]).item()


# -- the intersection --------------------------------------------------------------------------------------
def constant(value: float):
    """A policy that sends the same action ``value`` to every intersection copy."""

    def policy(td):
        return td.set("action", torch.full(td["speed"].shape, value))

    return policy


def styles_of(td) -> collections.Counter:
    """How many copies of an intersection rollout drove in each style."""
    return collections.Counter(
        INTERSECTION_STYLES[c] for c in intersection_style_class(td).flatten().tolist()
    )


def first_done(td) -> torch.Tensor:
    """The step of each copy's first done."""
    return td["next", "done"].squeeze(-1).float().argmax(-1)


def point_evaluation(n: int = 2, t: int = 9) -> Evaluation:
    """A graded POINT evaluation of ``n`` agents on straight ``t``-step paths (the second one mirrored)."""
    xy = torch.linspace(-0.9, 0.9, t)
    position = torch.stack([xy, 0.5 * torch.ones(t)], -1).expand(n, 1, t, 2).clone()
    position[1:] *= -1
    td = TensorDict(
        {
            ("next", "reward"): -torch.ones(n, 1, t, 1),
            ("next", "position"): position,
            ("next", "terminated"): torch.zeros(n, 1, t, 1, dtype=torch.bool),
            ("collector", "mask"): torch.ones(n, 1, t, dtype=torch.bool),
        },
        [n, 1, t],
    )
    return grade_rollout(td, POINT)


def make_point_agents(num_agents: int, seed: int):
    """``num_agents`` POINT actors as one population actor, and their critics, from ``seed``."""
    torch.manual_seed(seed)
    nets = [make_net() for _ in range(num_agents)]
    critics = [make_critic() for _ in range(num_agents)]
    return make_population_actor(nets, PointEnv(1).action_spec_unbatched), critics


def point_batch_with_gae(ppo, num_agents: int, envs: int, steps: int) -> TensorDict:
    """A POINT batch collected by ``ppo``'s actor, with its GAE entries."""
    data = collect_point_batch(ppo.actor, num_agents, envs, steps)
    with torch.no_grad():
        ppo.advantage_module(data)
    return data


def corrupted_copy(zoo: Path, out: Path) -> Path:
    """A copy of the zoo file ``zoo`` with one byte of its payload flipped (a module name in its pickle): the
    file still unpickles, only its SHA-256 tells."""
    data = bytearray(zoo.read_bytes())
    data[data.index(b"tensordict")] ^= 0x20
    out.write_bytes(bytes(data))
    return out
