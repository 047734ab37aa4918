"""The stages of HTSE before and around population training (paper Sec. III, Fig. 1-2)."""

from __future__ import annotations

import torch
from tqdm import tqdm

from torchrl_htse.data import NoveltySearchPolicy, TrajectoryDataset, UniformDataPolicy
from torchrl_htse.experiment import Population, RecipeRun, rng_state, set_rng_state
from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor
from torchrl_htse.objectives import TrajectoryEmbeddingLoss
from torchrl_htse.population import NonFiniteError, TrajectoryHold

from ._config import HTSEConfig
from ._meta_controller import MetaController


def collect_trajectory_dataset(cfg: HTSEConfig, run: RecipeRun) -> TrajectoryDataset:
    """Stage 1: the novelty-seeking data policy fills a trajectory dataset (paper Sec. III-A).

    Rolls out :class:`~torchrl_htse.data.NoveltySearchPolicy` (with ``cfg.data_policy="random"``, the
    ablation's :class:`~torchrl_htse.data.UniformDataPolicy`) on ``cfg.data_envs`` copies of the task until
    ``cfg.data_frames`` frames, logging each step to ``data.csv``.
    """
    task = cfg.task
    env = task.build(cfg.data_envs, seed=cfg.seed + 2)
    dataset = TrajectoryDataset(
        window=cfg.window, capacity=cfg.dataset_capacity, batch_size=cfg.embedding_batch
    )
    policy_class = UniformDataPolicy if cfg.data_policy == "random" else NoveltySearchPolicy
    policy = policy_class(env, dataset, rollout_steps=task.max_steps)
    frames = 0
    bar = run.progress(0, cfg.data_frames, "1/3 data policy")
    step = 0
    while frames < cfg.data_frames:
        # novelty distances and PPO split across the free cores; the physics steps in between are
        # single-threaded below 256 copies (default_nthread), so they do not compete with torch's threads
        with run.timed("data", threads=cfg.training_threads()):
            stats = policy.step()
        frames += int(stats["frames"])
        step += 1
        bar.update(int(stats["frames"]))
        bar.set_postfix(windows=len(dataset))
        run.log(step, {k: v for k, v in stats.items() if isinstance(v, int | float)}, file="data.csv")
    bar.close()
    env.close()
    return dataset


def fit_embedding_model(
    cfg: HTSEConfig, dataset: TrajectoryDataset, run: RecipeRun
) -> tuple[TrajectoryVAE, ZConditionedActor]:
    """Stage 2: train the trajectory VAE and the z-aligned policy on the dataset, Eq. (5).

    Minimises reconstruction + KL + alpha * contrastive (Eq. (2)) + BC (Eq. (3)) with Adam for
    ``cfg.embedding_steps`` steps of ``cfg.embedding_batch`` windows; logs to ``embedding.csv``.
    """
    sample = dataset.sample(3)
    observation_dim = sample["observation"].shape[-1]
    action_dim = sample["action"].shape[-1]
    vae = TrajectoryVAE.from_dims(observation_dim, z_dim=cfg.z_dim, hidden_size=cfg.embedding_hidden)
    z_actor = ZConditionedActor(
        observation_dim, action_dim, z_dim=cfg.z_dim, return_log_prob=True, max_scale=cfg.max_action_scale
    )
    loss = TrajectoryEmbeddingLoss(vae, z_actor, contrastive_coef=cfg.alpha, temperature=cfg.temperature)
    optimizer = torch.optim.Adam(loss.parameters(), lr=cfg.embedding_lr)
    bar = run.progress(0, cfg.embedding_steps, "2/3 embedding model")
    _fit(cfg, dataset, loss, optimizer, run, bar)
    bar.close()
    return vae, z_actor


def _fit(
    cfg: HTSEConfig,
    dataset: TrajectoryDataset,
    loss: TrajectoryEmbeddingLoss,
    optimizer: torch.optim.Optimizer,
    run: RecipeRun,
    bar: tqdm,
) -> None:
    """The embedding model's gradient steps, logged every 25 steps; each step's threads are chosen anew."""
    threads = cfg.training_threads()
    for step in range(1, cfg.embedding_steps + 1):
        with run.timed("embedding", threads=threads):  # LSTM steps split across the free cores
            out = loss(dataset.sample(cfg.embedding_batch))
            terms = {k: out[k] for k in out.keys() if k.startswith("loss_")}
            total = sum(terms.values())
            if not torch.isfinite(total):
                raise NonFiniteError(
                    f"embedding model: the loss is NaN or inf at step {step} "
                    f"({ {k: v.item() for k, v in terms.items()} }); a NaN in the trajectory data, or embedding_lr too large?",
                    [],
                )
            optimizer.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(loss.parameters(), 10.0)
            optimizer.step()
        bar.update(1)
        if step % 25 == 0 or step == cfg.embedding_steps:
            row = {f"embedding/{k}": v.item() for k, v in terms.items()}
            row["embedding/loss"] = total.item()
            bar.set_postfix(loss=f"{total.item():.3f}")
            run.log(step, row, file="embedding.csv")


def trajectory_embedding_stage(cfg: HTSEConfig, run: RecipeRun) -> tuple[TrajectoryVAE, ZConditionedActor]:
    """Stages 1-2 once per run: the dataset and the embedding model, saved as ``checkpoints/embedding_model.pt``.

    A resumed run whose embedding model is saved loads it (and the random state that followed it) instead
    of collecting and fitting again; one killed before that does both again, dropping their old rows.
    """
    stage = run.load_stage("embedding_model")
    if stage is not None:
        if "rng" in stage:  # the random state the population stage started from in the unbroken run
            set_rng_state(stage["rng"])
        return stage["vae"], stage["z_actor"]
    run.discard_rows("data.csv", "embedding.csv")  # a run killed in these stages does them again
    dataset = collect_trajectory_dataset(cfg, run)
    vae, z_actor = fit_embedding_model(cfg, dataset, run)
    run.save_stage("embedding_model", {"vae": vae, "z_actor": z_actor, "rng": rng_state()})
    return vae, z_actor


def make_meta_controller(
    cfg: HTSEConfig,
    z_actor: ZConditionedActor,
    vae: TrajectoryVAE,
    population: Population,
) -> MetaController:
    """Stage 3's meta controller over ``population`` with the config's K, M, theta and T (paper Sec. III-B).

    Selections evaluate on seed ``cfg.seed + 1`` (the population's evaluation seed) for the task's ``max_steps``,
    and new codes are drawn
    from a generator seeded ``cfg.seed + 4``; ``cfg.exploration_scale`` is the initial action noise of every
    new agent (:meth:`~torchrl_htse.modules.ZConditionedActor.clone_with_fixed_z`). With ``cfg.hold_coef > 0``
    the controller holds kept agents (a :class:`~torchrl_htse.population.TrajectoryHold`, set as the PPO
    learner's regularizer).
    """
    hold = None
    if cfg.hold_coef > 0:
        duration = cfg.selection_interval if cfg.hold_iterations is None else cfg.hold_iterations
        hold = TrajectoryHold(population.ppo.actor, coef=cfg.hold_coef, duration=duration)
        population.ppo.regularizer = hold
    return MetaController(
        z_actor,
        vae,
        population.collector,
        population.ppo,
        num_keep=cfg.num_keep,
        interval=cfg.selection_interval,
        theta=cfg.theta,
        window=cfg.window,
        eval_seed=cfg.seed + 1,
        eval_steps=cfg.task.max_steps,
        generator=torch.Generator().manual_seed(cfg.seed + 4),
        exploration_scale=cfg.exploration_scale,
        elitist=cfg.elitist,
        hold=hold,
        hold_success=cfg.hold_success,
        hold_kept=cfg.hold_kept,
        hold_first_episode=cfg.hold_first_episode,
        selection=cfg.selection,
        keep_successful=cfg.keep_successful,
    )
