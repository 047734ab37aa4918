"""The policy zoo: the good, different policies a run found, in one file that loads without the run.

A quality-diversity run exists to hand over several policies. :func:`export_population` writes the agents of a
population (each one's network, its ``z`` where it has one, its return, success and route class in the
run's deterministic evaluation, and its behaviour trajectory there) with the task's name and specs into one
file; :func:`load_population` gives them back as ready TorchRL actors in any process, without the run
directory, the recipe or the optimiser state. Every recipe writes ``zoo.pt`` into its run directory; for an
older run, rebuild it from the last checkpoint:

    python -m torchrl_htse.zoo export runs/htse_point-<time> [--out zoo.pt]

:func:`zoo_archive` is the zoo as a pyribs archive (the metrics' grid archive over final behaviours, the
agents' flattened parameters as solutions), and ``--format ribs`` writes it pickled for a pyribs user
(:func:`export_archive`; needs the extra ``[qd]``):

    python -m torchrl_htse.zoo export runs/htse_point-<time> --format ribs   # RUN_DIR/archive.pkl

The file carries the SHA-256 of its content, and :func:`load_population` refuses one that does not match it
(a corrupted copy), naming the file. A zoo written before zoos carried it (version 2) loads with an
:class:`UncheckedZooWarning`; export it again to add the digest.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> from torchrl_htse.experiment import PopulationConfig, make_population
    >>> from torchrl_htse.tasks import POINT
    >>> population = make_population(PopulationConfig(num_agents=3, envs_per_agent=1, steps_per_iteration=8))
    >>> path = export_population(population, Path(tempfile.mkdtemp()) / "zoo.pt", task=POINT, eval_seed=1)
    >>> population.collector.shutdown()
    >>> zoo = load_population(path)  # in any process: no run directory, recipe or optimiser needed
    >>> best = max(zoo.agents, key=lambda agent: agent.return_)
    >>> len(zoo.agents), zoo.task_name, best.route in POINT.route_names
    (3, 'point', True)
    >>> zoo.task.build((1, 1)).rollout(5, best.actor)["action"].shape
    torch.Size([1, 1, 5, 2])
    >>> archive = zoo_archive(zoo)  # a pyribs GridArchive (extra [qd]): the metrics' archive of these agents
    >>> type(archive).__name__, float(archive.stats.obj_max) == best.return_
    ('GridArchive', True)
"""

from __future__ import annotations

import argparse
import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from torchrl_htse.experiment import Evaluation, Population, evaluate_population
from torchrl_htse.experiment._rundir import atomic_write_bytes
from torchrl_htse.experiment._zoo import (
    UncheckedZooWarning,
    Zoo,
    ZooAgent,
    export_population,
    load_population,
)
from torchrl_htse.tasks import Task

__all__ = [
    "RebuiltRun",
    "UncheckedZooWarning",
    "Zoo",
    "ZooAgent",
    "export_archive",
    "export_population",
    "export_run",
    "load_population",
    "rebuild_population",
    "zoo_archive",
]


@dataclass
class RebuiltRun:
    """A run's population rebuilt from its run directory, with what an export of it needs."""

    population: Population
    cfg: Any  #: the run's config
    task: Task
    z: torch.Tensor | None  #: the agents' codes (HTSE), else None
    embed: Callable[[Evaluation], torch.Tensor] | None  #: HTSE's selection embedding of an evaluation
    iteration: int  #: the training iteration of the agents


def rebuild_population(run_dir: str | Path, iteration: int | None = None) -> RebuiltRun:
    """The population of ``run_dir`` (HTSE, DvD-PPO or QD-PPO), rebuilt from its config and last checkpoint.

    Args:
        run_dir: the run directory.
        iteration: take the agents of this evaluation (kept by the run's report in ``checkpoints/agents/``)
            instead of the last checkpoint's.

    Raises:
        ValueError: naming the file or the iterations there are, if the run has no such population.
    """
    from torchrl_htse.experiment import RunDirectory, config_from_dict, kept_agents
    from torchrl_htse.experiment._rundir import read_json

    run_dir = Path(run_dir)
    if run_dir.is_file():
        raise ValueError(
            f"run_dir must be a run directory; {run_dir} is a file (a zoo file is shown as it is: "
            "python -m torchrl_htse.show ZOO)"
        )
    saved = read_json(run_dir / "config.json")
    directory = RunDirectory(run_dir.parent, run_dir.name, exact_name=True)
    state = directory.load_checkpoint("last.pt")
    if state is None:
        raise ValueError(
            f"{run_dir / 'checkpoints' / 'last.pt'} does not exist: the run has no population to export"
        )
    saved = {**saved, "resume": None}
    z, embed = None, None
    if "z_dim" in saved:
        from torchrl_htse.experiment import make_population
        from torchrl_htse.htse import HTSEConfig, evaluation_states, trajectory_embedding

        cfg = config_from_dict(HTSEConfig, saved)
        stage = directory.load_checkpoint("embedding_model.pt")
        z_actor, vae = stage["z_actor"], stage["vae"]
        nets = [z_actor.clone_with_fixed_z(torch.zeros(cfg.z_dim)).module[0] for _ in range(cfg.num_agents)]
        population = make_population(cfg, nets)
        z = state["controller"]["z"]

        def embed(evaluation: Evaluation) -> torch.Tensor:
            states, _ = evaluation_states(evaluation.rollout, z_actor.observation_key)
            return trajectory_embedding(vae, states, cfg.window)

    elif "dvd_lambda" in saved:
        from torchrl_htse.baselines.dvd import DvDConfig, make_dvd_population

        cfg = config_from_dict(DvDConfig, saved)
        population, _ = make_dvd_population(cfg)
    elif "novelty_k" in saved:
        from torchrl_htse.baselines.qd import QDConfig, make_qd_population

        cfg = config_from_dict(QDConfig, saved)
        population = make_qd_population(cfg)
    else:
        raise ValueError(f"{run_dir / 'config.json'} is not the config of an HTSE, DvD-PPO or QD-PPO run")
    population.load_state_dict(state["population"])
    at = int(state.get("iteration", cfg.iterations))
    if iteration is not None:
        kept = kept_agents(run_dir)
        if iteration not in kept:
            raise ValueError(
                f"iteration must be one of the evaluations whose agents {run_dir} kept: "
                f"{list(kept) or 'none (the run predates kept agents)'}; got {iteration}"
            )
        agents = torch.load(kept[iteration], weights_only=False)
        population.collector.population.load_state_dict(agents["policy"])
        population.collector.update_policy_weights_()
        z, at = agents["codes"], iteration
    return RebuiltRun(population, cfg, cfg.task, z, embed, at)


def export_run(run_dir: str | Path, out: str | Path | None = None, *, iteration: int | None = None) -> Path:
    """Write the zoo of a run directory: its last checkpoint's agents, or those of evaluation ``iteration``.

    The agents are evaluated on the run's evaluation seed, so their recorded returns are the run's own
    (at ``iteration``: the returns of that row of ``eval.csv``). Default ``out``: ``RUN_DIR/zoo.pt``, or
    ``RUN_DIR/zoo-<iteration>.pt``.
    """
    run_dir = Path(run_dir)
    if out is not None and Path(out).is_dir():
        raise ValueError(f"out must be the zoo file to write, e.g. {Path(out) / 'zoo.pt'}; {out} is a folder")
    rebuilt = rebuild_population(run_dir, iteration)
    if out is None:
        out = run_dir / ("zoo.pt" if iteration is None else f"zoo-{iteration}.pt")
    collector = rebuilt.population.collector
    try:
        evaluation = evaluate_population(collector, rebuilt.task, seed=rebuilt.cfg.seed + 1)
        return export_population(
            rebuilt.population,
            out,
            task=rebuilt.task,
            evaluation=evaluation,
            eval_seed=rebuilt.cfg.seed + 1,
            z=rebuilt.z,
            embedding=None if rebuilt.embed is None else rebuilt.embed(evaluation),
            iteration=rebuilt.iteration,
            task_options=rebuilt.cfg.task_options,
            run=str(run_dir),
        )
    finally:
        collector.shutdown()


def zoo_archive(zoo: Zoo, *, cells: tuple[int, int] = (10, 10), cvt_cells: int = 50, seed: int = 0) -> Any:
    """The zoo's agents as a pyribs archive: the archive behind the run's ``eval/coverage`` and ``eval/qd_score``.

    Each agent goes in at its final behaviour (the measures) with its recorded return (the objective), on the
    arena and QD-score offset :func:`torchrl_htse.metrics.population_metrics` uses for the task
    (:func:`~torchrl_htse.metrics.archive_settings`): a ``GridArchive`` of ``cells`` for a 2-D behaviour, a
    ``CVTArchive`` of ``cvt_cells`` centroids over :func:`~torchrl_htse.metrics.derived_ranges` otherwise. The
    solutions are the agents' flattened parameters (``torch.nn.utils.parameters_to_vector(agent.net.parameters())``),
    the extra field ``agent`` their slots.

    Raises:
        ImportError: without pyribs (``pip install torchrl_htse[qd]``).
        ValueError: for a task without archive metrics (:attr:`Task.archive_metrics <torchrl_htse.tasks.Task>`).

    The module's example builds one; ``tests/test_archive.py`` checks it against a run's logged metrics.
    """
    from torchrl_htse.archive import cvt_archive, grid_archive, require_ribs
    from torchrl_htse.metrics import archive_settings, derived_ranges

    require_ribs("zoo_archive")
    task = zoo.task
    if not task.archive_metrics:
        raise ValueError(
            f"task {task.name!r} has no archive metrics (Task.archive_metrics is False): its final behaviours "
            "say nothing a grid of them could show"
        )
    positions = torch.stack([agent.trajectory for agent in zoo.agents])
    lengths = torch.tensor([agent.length for agent in zoo.agents])
    returns = torch.tensor([agent.return_ for agent in zoo.agents])
    final = positions[torch.arange(len(zoo.agents)), lengths - 1]
    solutions = torch.stack(
        [torch.nn.utils.parameters_to_vector(agent.net.parameters()).detach() for agent in zoo.agents]
    )
    agents = [agent.index for agent in zoo.agents]
    if positions.shape[-1] == 2:
        arena, offset = archive_settings(positions, returns, arena=task.arena, qd_offset=task.qd_offset)
        return grid_archive(
            final, returns, arena, cells=cells, offset=offset, solutions=solutions, agents=agents
        )
    offset = returns.min().item() if task.qd_offset is None else task.qd_offset
    return cvt_archive(
        final,
        returns,
        derived_ranges(positions),
        cells=cvt_cells,
        offset=offset,
        seed=seed,
        solutions=solutions,
        agents=agents,
    )


def export_archive(source: str | Path, out: str | Path | None = None) -> Path:
    """Write the pyribs archive of a run (its ``zoo.pt``, exported from its last checkpoint if missing) or of a
    zoo file, pickled: a pyribs user loads it with ``pickle.load`` and needs nothing of this library.

    Default ``out``: ``archive.pkl`` in the run directory, or ``<zoo>-archive.pkl`` beside a zoo file.
    """
    source = Path(source)
    if out is not None and Path(out).is_dir():
        raise ValueError(
            f"out must be the file to write, e.g. {Path(out) / 'archive.pkl'}; {out} is a folder"
        )
    if source.is_file():
        zoo_path, default = source, source.with_name(f"{source.stem}-archive.pkl")
    else:
        zoo_path = source / "zoo.pt"
        if not zoo_path.exists():
            export_run(source, zoo_path)
        default = source / "archive.pkl"
    archive = zoo_archive(load_population(zoo_path))
    return atomic_write_bytes(default if out is None else out, pickle.dumps(archive))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m torchrl_htse.zoo", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    export = sub.add_parser("export", help="write the zoo of a run directory from its last checkpoint")
    export.add_argument(
        "run_dir", type=Path, help="the run directory (with --format ribs: or a zoo file)", metavar="RUN_DIR"
    )
    export.add_argument("--out", type=Path, default=None, help="the file (default: RUN_DIR/zoo.pt)")
    export.add_argument(
        "--iteration",
        type=int,
        default=None,
        help="the agents of this evaluation (default: the last checkpoint's)",
    )
    export.add_argument(
        "--format",
        choices=("zoo", "ribs"),
        default="zoo",
        help="zoo: the zoo file; ribs: its pyribs archive, pickled (default: RUN_DIR/archive.pkl; needs [qd])",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    try:
        if args.format == "ribs":
            if args.iteration is not None:
                raise ValueError(
                    "--iteration: export that zoo first (zoo export RUN --iteration I), then its archive"
                )
            out = export_archive(args.run_dir, args.out)
        else:
            out = export_run(args.run_dir, args.out, iteration=args.iteration)
    except (ValueError, ImportError) as error:
        raise SystemExit(f"error: {error}") from None
    if args.format == "ribs":
        from torchrl_htse.archive import archive_scores

        with open(out, "rb") as f:
            scores = archive_scores(pickle.load(f))
        print(f"{out}: " + ", ".join(f"{k} {v:.4g}" for k, v in scores.items()))
        return
    zoo = load_population(out)
    best = max(zoo.agents, key=lambda agent: agent.return_)
    print(
        f"{out}: {len(zoo.agents)} agents of {zoo.task_name} at iteration {zoo.iteration}; "
        f"best agent {best.index}, return {best.return_:.1f}"
    )


if __name__ == "__main__":
    main()
