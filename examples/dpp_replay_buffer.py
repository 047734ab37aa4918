"""Diverse, high-reward replay batches for any TorchRL learner, with ``DPPSubsample``.

Nothing here is HTSE: a random policy fills a replay buffer with Pendulum transitions, and each
sampled batch of ``batch_size`` transitions is cut down to ``k`` that are both rewarding and
spread over the state space. Three ways to get ``k`` transitions are compared:

- ``random``: a plain uniform sample of ``k``;
- ``top-k``: the ``k`` best rewards of a sample of ``batch_size``;
- ``dpp``: ``DPPSubsample(k, theta)`` on a sample of ``batch_size`` (quality = reward, diversity =
  states), for a few values of the trade-off ``theta`` (0: diversity alone; towards 1: top-k).

The embedding is a set of random Fourier features of the observation, so that the cosine similarity
of two embeddings approximates a Gaussian kernel between their states; it is one more transform
in the buffer, composed in front of ``DPPSubsample``. ``coverage`` counts the cells of an
(angle x angular-velocity) grid that a batch touches.

Run: ``python examples/dpp_replay_buffer.py [--frames 2000] [--k 32] [--thetas 0 0.3 0.6]``
"""

from __future__ import annotations

import argparse
import math

import torch
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import GymEnv, Transform

from torchrl_htse.dpp import DPPSubsample

REWARD = ("next", "reward")


class RandomFourierFeatures(Transform):
    """``observation -> embedding``: ``cos(W x + b)``, whose dot products approximate ``exp(-|x - y|^2 / 2 s^2)``."""

    def __init__(self, lengthscale: torch.Tensor, features: int = 64, seed: int = 0) -> None:
        super().__init__(in_keys=["observation"], out_keys=["embedding"])
        g = torch.Generator().manual_seed(seed)
        weight = torch.randn(lengthscale.numel(), features, generator=g) / lengthscale.unsqueeze(-1)
        self.register_buffer("weight", weight)
        self.register_buffer("bias", torch.rand(features, generator=g) * 2 * math.pi)

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        return torch.cos(observation @ self.weight + self.bias)


def coverage(observation: torch.Tensor, angle_bins: int = 12, speed_bins: int = 8) -> int:
    """How many (angle, angular velocity) cells a batch of Pendulum observations touches."""
    angle = torch.atan2(observation[:, 1], observation[:, 0])  # [-pi, pi]
    a = ((angle + math.pi) / (2 * math.pi) * angle_bins).long().clamp(0, angle_bins - 1)
    s = ((observation[:, 2] + 8.0) / 16.0 * speed_bins).long().clamp(0, speed_bins - 1)
    return len(set((a * speed_bins + s).tolist()))


def main(
    frames: int = 2000,
    batch_size: int = 256,
    k: int = 32,
    rounds: int = 20,
    thetas: tuple[float, ...] = (0.0, 0.3, 0.6),
    seed: int = 0,
) -> dict[str, dict[str, float]]:
    """Fills a buffer, draws ``rounds`` batches of ``k`` per method, prints and returns their scores."""
    torch.manual_seed(seed)
    env = GymEnv("Pendulum-v1")
    env.set_seed(seed)
    data = env.rollout(frames, break_when_any_done=False)  # random actions
    env.close()

    def buffer(size: int) -> ReplayBuffer:
        rb = ReplayBuffer(storage=LazyTensorStorage(frames), batch_size=size)
        rb.extend(data)
        return rb

    plain, wide = buffer(k), buffer(batch_size)

    def top_k():
        batch = wide.sample()
        return batch[batch[REWARD].squeeze(-1).topk(k).indices]

    methods = {"random": plain.sample, "top-k": top_k}
    lengthscale = 0.3 * data["observation"].std(dim=0)  # per feature: theta-dot spans [-8, 8]
    for theta in thetas:
        diverse = buffer(batch_size)
        diverse.append_transform(RandomFourierFeatures(lengthscale, seed=seed))
        diverse.append_transform(DPPSubsample(k, theta, in_keys=("embedding", REWARD)))
        methods[f"dpp theta={theta}"] = diverse.sample

    report = {}
    for name, draw in methods.items():
        batches = [draw() for _ in range(rounds)]
        report[name] = {
            "mean_reward": sum(b[REWARD].mean().item() for b in batches) / rounds,
            "coverage": sum(coverage(b["observation"]) for b in batches) / rounds,
        }
    print(f"{k} of {batch_size} sampled transitions, mean over {rounds} batches")
    print(f"{'':>15}  {'mean reward':>11}  {'cells covered':>13}")
    for name, row in report.items():
        print(f"{name:>15}  {row['mean_reward']:>11.3f}  {row['coverage']:>13.1f}")
    return report


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--k", type=int, default=32)
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--thetas", type=float, nargs="+", default=[0.0, 0.3, 0.6])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    main(args.frames, args.batch_size, args.k, args.rounds, tuple(args.thetas), args.seed)
