"""SAC with uniform, prioritized or DPP replay: one flag, everything else equal (issue 34).

1. one SAC agent (TorchRL's ``SACLoss``: a TanhNormal actor, two Q-networks with target copies updated
   by ``SoftUpdate``, the entropy coefficient learned) collects from ``num_envs`` copies of the task with
   a TorchRL ``Collector``, random actions for the first ``init_random_frames``;
2. each iteration's frames go into a ``TensorDictReplayBuffer``, and ``updates_per_iteration`` gradient
   steps train on batches the sampler chooses (``--replay``):
   * ``uniform``: TorchRL's ``RandomSampler``;
   * ``prioritized``: proportional PER (TorchRL's ``PrioritizedSampler``, or ``TensorPrioritizedSampler``,
     the same law on plain tensors, where TorchRL's C++ extension does not load), TD errors as priorities
     and importance weights in the loss;
   * ``dpp``: ``DPPSampler``: each batch is one greedy MAP on a uniform pool of ``dpp_pool_factor * batch``
     entries, diverse over ``dpp_key`` (``observation``, ``next.position``, any stored entry) and good by
     ``dpp_quality`` (the stored TD errors, or a stored entry such as ``next.reward``), traded by
     ``dpp_theta`` (Eq. 6-8: 0 diversity alone, towards 1 quality alone);
3. every ``eval_interval`` iterations the deterministic policy runs ``eval_episodes`` episodes, graded as
   the task grades any policy (return; success and routes where the task has them).

    python recipes/sac_dpp_replay.py --help
    python recipes/sac_dpp_replay.py --env point --replay dpp --dpp-key next.position
    python recipes/sac_dpp_replay.py --env maze --replay prioritized
    python recipes/sac_dpp_replay.py --env gym:Pendulum-v1 --replay uniform

Writes ``runs/sac_<replay>_<env>-<time>/``: config.json, metrics.csv (per iteration: losses, alpha,
``replay/sample_ms``, ``replay/num_greedy``, ``replay/coverage``: the share of a 10 x 10 grid over the task's
arena that the iteration's replayed positions fall in), eval.csv, checkpoints/last.pt (networks, optimiser, buffer),
summary.json (``final``: return and success of the last evaluation). ``--resume RUN`` continues from the
last checkpoint with a fresh collector (new episodes: not bit for bit the unbroken run).
"""

from __future__ import annotations

import csv
import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import PrioritizedSampler
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_htse._provenance import source_commit
from torchrl_htse.dpp import DPPSampler, TensorPrioritizedSampler
from torchrl_htse.experiment import (
    RecipeRun,
    grade_rollout,
    require_positive,
    require_positive_ints,
    seed_everything,
)
from torchrl_htse.metrics import grid_cells
from torchrl_htse.tasks import Task, resolve_task

#: the entries of SACLoss's output that metrics.csv records (train/<name>, means over the iteration's updates)
LOSSES = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy")


@dataclass
class Config:
    """SAC on any task of the library; the replay sampler is the one thing ``--replay`` changes."""

    env: str = "point"
    """task: a registered task (point, maze, intersection, or one of register_task) or gym:<gymnasium id>"""
    position_key: str | None = None
    """gym:<id> only: the observation entry copied to 'position' (the behaviour the task grades)"""
    success_key: str | None = None
    """gym:<id> only: the info entry that says an episode succeeded"""
    max_steps: int | None = None
    """gym:<id> only: episode length (default: the id's own limit)"""
    gym_kwargs: str | None = None
    """gym:<id> only: a JSON object passed to gymnasium.make"""
    replay: Literal["uniform", "prioritized", "dpp"] = "uniform"
    """how replay batches are drawn: uniform, prioritized (PER on TD errors) or dpp (DPPSampler)"""
    dpp_key: str = "observation"
    """dpp: the stored entry the batch is diverse over; nested keys with dots (next.position)"""
    dpp_quality: str = "td_error"
    """dpp: td_error (the TD errors the loss writes, stored as priorities) or a stored entry (next.reward)"""
    dpp_theta: float = 0.5
    """dpp: quality-diversity trade-off in [0, 1): 0 diversity alone, towards 1 the pool's best by quality"""
    dpp_pool_factor: int = 4
    """dpp: candidates per batch entry; each batch is one greedy MAP on dpp_pool_factor * batch_size"""
    per_alpha: float = 0.6
    """prioritized: priority exponent"""
    per_beta: float = 0.4
    """prioritized: importance-weight exponent"""
    num_envs: int = 8
    """environments collected from"""
    frames_per_iteration: int = 256
    """frames collected per iteration (over all environments)"""
    iterations: int = 400
    """iterations: collect frames_per_iteration, then updates_per_iteration gradient steps"""
    updates_per_iteration: int = 64
    """gradient steps per iteration"""
    init_random_frames: int = 5000
    """frames of random actions before the policy acts, and before the first update"""
    buffer_size: int = 100_000
    """replay capacity (entries)"""
    batch_size: int = 256
    """replay batch per gradient step"""
    hidden: int = 256
    """units of each of the two hidden layers of the actor and the Q-networks"""
    lr: float = 3e-4
    """Adam learning rate of the actor, the Q-networks and the entropy coefficient"""
    gamma: float = 0.99
    """discount"""
    tau: float = 0.005
    """target-network update rate (SoftUpdate)"""
    eval_interval: int = 20
    """iterations between deterministic evaluations"""
    eval_episodes: int = 8
    """episodes per evaluation"""
    checkpoint_interval: int = 20
    """iterations between checkpoints"""
    seed: int = 0
    """seed of everything random"""
    runs: Path = Path("runs")
    """folder under which the run directory is created"""
    resume: Path | None = None
    """run directory to resume from its last checkpoint (its saved config is used)"""
    threads: int | None = None
    """CPU cores this run may use (default: the machine's share, as every recipe)"""
    train_threads: int | None = None
    """torch threads of the gradient steps (default: 1; collection keeps one)"""
    logger: tuple[Literal["csv", "tensorboard", "wandb", "mlflow"], ...] = ("csv",)
    """TorchRL loggers the run also logs to (the CSV files are always written)"""
    wandb: bool = False
    """also log to Weights & Biases (the same as --logger wandb)"""
    wandb_mode: str = "offline"
    """wandb mode: offline, online or disabled"""
    progress: bool = True
    """show a progress bar"""

    @property
    def task(self) -> Task:
        options = {"position_key": self.position_key, "success_key": self.success_key}
        options |= {"max_steps": self.max_steps, "gym_kwargs": self.gym_kwargs}
        return resolve_task(self.env, **{k: v for k, v in options.items() if v is not None})

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field out of range (before the run directory is made)."""
        self.task  # noqa: B018 (resolving checks env and its gym options)
        require_positive_ints(
            self, "num_envs", "frames_per_iteration", "iterations", "updates_per_iteration", "buffer_size",
            "batch_size", "hidden", "eval_interval", "eval_episodes", "checkpoint_interval", "dpp_pool_factor",
        )  # fmt: skip
        require_positive_ints(self, "threads", "train_threads", allow_none=True)
        require_positive(self, "lr", "tau")
        if self.frames_per_iteration % self.num_envs:
            raise ValueError(f"num_envs must divide frames_per_iteration, got {self.num_envs}")
        if not 0 <= self.gamma <= 1:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma!r}")
        if not 0 <= self.dpp_theta < 1:
            raise ValueError(f"dpp_theta must be in [0, 1), got {self.dpp_theta!r}")
        if self.per_alpha < 0 or self.per_beta < 0:
            raise ValueError(
                f"per_alpha and per_beta must be >= 0, got {self.per_alpha!r}, {self.per_beta!r}"
            )
        if self.init_random_frames < 0 or self.seed < 0:
            raise ValueError("init_random_frames and seed must be >= 0")
        if self.replay == "dpp":
            make_sampler(self)  # DPPSampler checks its own options


def nested(key: str) -> str | tuple[str, ...]:
    """``"next.position"`` -> ``("next", "position")``: a nested TensorDict key from the command line."""
    return tuple(key.split(".")) if "." in key else key


def make_sampler(cfg: Config):
    """The one thing ``--replay`` changes."""
    if cfg.replay == "uniform":
        return RandomSampler()
    if cfg.replay == "prioritized":
        try:  # TorchRL's own, where its C++ segment trees load
            return PrioritizedSampler(cfg.buffer_size, alpha=cfg.per_alpha, beta=cfg.per_beta)
        except RuntimeError:
            return TensorPrioritizedSampler(cfg.buffer_size, alpha=cfg.per_alpha, beta=cfg.per_beta)
    quality = None if cfg.dpp_quality == "td_error" else nested(cfg.dpp_quality)
    return DPPSampler(
        cfg.buffer_size, nested(cfg.dpp_key), quality_key=quality, theta=cfg.dpp_theta,
        pool_factor=cfg.dpp_pool_factor,
    )  # fmt: skip


def make_sac(action_spec, hidden: int, example) -> tuple[ProbabilisticActor, ValueOperator]:
    """The actor (TanhNormal within ``action_spec``'s bounds) and one Q-network (SACLoss makes two of it), their
    lazy layers sized on ``example`` (a tensordict with an ``observation``, e.g. an env's reset)."""
    actions = action_spec.shape[-1]
    actor_net = nn.Sequential(
        MLP(out_features=2 * actions, num_cells=[hidden, hidden]), NormalParamExtractor()
    )
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        return_log_prob=False,
    )
    qvalue = ValueOperator(MLP(out_features=1, num_cells=[hidden, hidden]), in_keys=["observation", "action"])
    with torch.no_grad():  # lazy layers take their sizes from the example
        qvalue(actor(example.select("observation").clone()))
    return actor, qvalue


def make_sac_loss(
    actor: ProbabilisticActor, qvalue: ValueOperator, *, gamma: float, tau: float, lr: float
) -> tuple[SACLoss, SoftUpdate, torch.optim.Optimizer]:
    """TorchRL's ``SACLoss`` (two Q-networks, delayed targets, learned entropy coefficient), its ``SoftUpdate``
    and one Adam over all its parameters."""
    loss = SACLoss(actor, qvalue, num_qvalue_nets=2, loss_function="l2", delay_qvalue=True)
    loss.make_value_estimator(gamma=gamma)
    return loss, SoftUpdate(loss, tau=tau), torch.optim.Adam(loss.parameters(), lr=lr)


def evaluate(actor, task: Task, episodes: int, seed: int) -> dict[str, float]:
    """``episodes`` deterministic episodes graded by the task (each episode one "agent" of grade_rollout)."""
    env = task.build((episodes, 1), seed=seed)
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            rollout = env.rollout(task.max_steps, actor, break_when_any_done=False)
    finally:
        env.close(raise_if_closed=False)
    done = rollout["next", "done"].squeeze(-1).int()
    rollout["collector", "mask"] = (done.cumsum(-1) - done) == 0  # up to each episode's first end
    evaluation = grade_rollout(rollout, task)
    out = {"eval/return": evaluation.returns.mean().item()}
    if evaluation.reached_goal is not None:
        out["eval/success_rate"] = evaluation.reached_goal.float().mean().item()
    return out


def mean_replay_coverage(metrics: Path) -> float | None:
    """The mean of ``replay/coverage`` over the iterations of ``metrics.csv`` that trained (a resumed run's too)."""
    with open(metrics, newline="") as f:
        values = [float(row["replay/coverage"]) for row in csv.DictReader(f) if row.get("replay/coverage")]
    values = [v for v in values if v == v]  # before the first update the column is NaN
    return sum(values) / len(values) if values else None


def main(cfg: Config) -> dict[str, Any]:
    with RecipeRun(cfg, f"sac_{cfg.replay}") as run:
        cfg = run.cfg
        seed_everything(cfg.seed)
        torch.set_num_threads(1)
        task = cfg.task
        resumed = run.resume_state()

        # 1. the agent, its loss (two Q-networks, targets, learned entropy coefficient) and its optimiser
        env = task.build((cfg.num_envs,), seed=cfg.seed)
        actor, qvalue = make_sac(env.action_spec_unbatched, cfg.hidden, env.reset())
        loss, target, optimizer = make_sac_loss(actor, qvalue, gamma=cfg.gamma, tau=cfg.tau, lr=cfg.lr)

        # 2. the replay buffer: the sampler is the one thing --replay changes
        sampler = make_sampler(cfg)
        rb = TensorDictReplayBuffer(
            storage=LazyTensorStorage(cfg.buffer_size), sampler=sampler, batch_size=cfg.batch_size
        )
        first = run.restore(resumed, loss=loss, optimizer=optimizer, replay=rb)
        collector = Collector(
            env,
            actor,
            frames_per_batch=cfg.frames_per_iteration,
            total_frames=-1,
            init_random_frames=cfg.init_random_frames if first == 0 else 0,
            auto_register_policy_transforms=False,
        )

        summary: dict[str, Any] = {"replay": cfg.replay, "env": task.name}
        frames = first * cfg.frames_per_iteration
        # the replayed states' spread: the share of a 10 x 10 grid over the task's arena their positions fall in
        arena = task.arena if task.behaviour_key in env.observation_spec.keys(True) else None
        columns = (
            [f"train/{k}" for k in LOSSES]
            + ["replay/sample_ms"]
            + ["replay/num_greedy"] * (cfg.replay == "dpp")
            + ["replay/coverage"] * (arena is not None)
        )

        for iteration, batch in run.iterations(collector, first):
            rb.extend(batch.reshape(-1))
            frames += batch.numel()
            row = {"train/frames": frames, "train/reward": batch["next", "reward"].mean().item()}
            row |= dict.fromkeys(columns, float("nan"))  # before the first update: the CSV has every column
            if frames >= cfg.init_random_frames and len(rb) >= cfg.batch_size:
                sums = dict.fromkeys(LOSSES, 0.0)
                sample_seconds = 0.0
                cells: set[int] = set()
                with run.timed("update", threads=cfg.train_threads or 1):
                    for _ in range(cfg.updates_per_iteration):
                        start = time.perf_counter()
                        sample = rb.sample()
                        sample_seconds += time.perf_counter() - start
                        if arena is not None:
                            cells.update(grid_cells(sample[task.behaviour_key][..., :2], arena).tolist())
                        losses = loss(sample)
                        total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
                        optimizer.zero_grad()
                        total.backward()
                        optimizer.step()
                        target.step()
                        rb.update_tensordict_priority(sample)  # TD errors: PER's and DPP's quality
                        for key in LOSSES:
                            sums[key] += losses[key].item()
                row |= {f"train/{k}": v / cfg.updates_per_iteration for k, v in sums.items()}
                row["replay/sample_ms"] = 1e3 * sample_seconds / cfg.updates_per_iteration
                if cfg.replay == "dpp":
                    row["replay/num_greedy"] = sampler.num_greedy
                if arena is not None:
                    row["replay/coverage"] = len(cells) / 100
            run.log(iteration, row)
            if iteration % cfg.eval_interval == 0 or iteration == cfg.iterations:
                final = evaluate(actor, task, cfg.eval_episodes, seed=cfg.seed + 1)
                run.log(iteration, final, file="eval.csv")
                run.set_postfix(ret=f"{final['eval/return']:.1f}")
                summary["final"] = {k.removeprefix("eval/"): v for k, v in final.items()} | {
                    "iteration": iteration
                }
            run.checkpoint(iteration, loss=loss, optimizer=optimizer, replay=rb)
        collector.shutdown()
        summary["replay_coverage"] = (
            mean_replay_coverage(run.path / "metrics.csv") if arena is not None else None
        )
        summary |= {"frames": frames, "seconds": run.timings(), "config": dataclasses.asdict(cfg)}
        summary["commit"] = source_commit()  # the code that finished the run
        run.write_json("summary.json", summary)
    return summary


if __name__ == "__main__":
    import tyro

    main(tyro.cli(Config))
