"""What every population recipe reports: evaluation rows, selection records, figures and the summary."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from torchrl_htse._provenance import source_commit
from torchrl_htse.plotting import (
    plot_best_trajectories,
    plot_population_snapshots,
    plot_reward_curves,
    plot_timeline,
    save_figure,
)
from torchrl_htse.tasks import Task

from ._evaluation import Evaluation, evaluate_population
from ._run import RecipeRun
from ._rundir import JSONListWriter
from ._selection import SelectionRecord
from ._timeline import (
    TIMELINE,
    CodeBook,
    Lineage,
    append_rows,
    drop_rows_after,
    read_timeline,
    timeline_archive_scores,
    timeline_rows,
    timeline_summary,
)
from ._zoo import export_population

#: The folder under ``checkpoints/`` where :meth:`PopulationReport.evaluate` keeps the agents it evaluated.
AGENTS_DIR = "agents"


def kept_agents(run_dir: str | Path) -> dict[int, Path]:
    """The agents a run kept at its evaluations: iteration -> ``checkpoints/agents/<iteration>.pt``.

    Examples:
        >>> import tempfile
        >>> kept_agents(tempfile.mkdtemp())
        {}
    """
    folder = Path(run_dir) / "checkpoints" / AGENTS_DIR
    found = {int(p.stem): p for p in folder.glob("[0-9]*.pt")} if folder.is_dir() else {}
    return dict(sorted(found.items()))


class PopulationReport:
    """Evaluations, selection events and final figures of one run, graded the same way for every algorithm.

    * :meth:`evaluate` every ``cfg.eval_interval`` iterations: a deterministic rollout of all agents,
      one ``eval.csv`` row (every metric of :func:`torchrl_htse.metrics.population_metrics` under
      ``eval/``, and each agent's return), the progress bar's median return and route count;
    * :meth:`record_selection`: ``selections.json`` (every event so far) and a ``selections.csv`` row,
      with a snapshot of the population's trajectories just before the selection;
    * every evaluation also appends to ``timeline.csv`` a row per agent (``eval`` for the trained population,
      ``post`` after a selection, ``recall`` after a final recall) with each slot's lineage through the
      selections (:mod:`torchrl_htse.experiment._timeline`);
    * :meth:`finish`: final evaluation, the figures and ``summary.json``, with the trained population's
      successful route classes ever and at the end (:func:`~torchrl_htse.experiment._timeline.timeline_summary`);
      :meth:`write_zoo`: the final agents as ``zoo.pt``. Every task gets the reward curves with mutations,
      the timeline (``timeline.png``), and the best 5 trajectories and the population before the last two
      selections (drawn on the task's layout where it has one, :attr:`~torchrl_htse.tasks.Task.draw`); a task with
      figures of its own (:attr:`~torchrl_htse.tasks.Task.figures`, e.g. the intersection's speeds and
      driving styles, paper Fig. 3c and 5) draws those instead.

    Every evaluation also keeps the agents it evaluated: their weights (and codes, where ``codes`` is given) in
    ``checkpoints/agents/<iteration>.pt``, a few hundred kilobytes each, so that a zoo can be exported from any
    evaluation afterwards (``python -m torchrl_htse.zoo export RUN_DIR --iteration I``).

    Args:
        run: the recipe run.
        task: the task the population runs on.

    Keyword Args:
        eval_seed: seed of the evaluation rollouts.
        codes: ``codes() -> [N, d]``, the agents' codes now (HTSE's ``z``), kept with their weights.
    """

    def __init__(
        self,
        run: RecipeRun,
        task: Task,
        *,
        eval_seed: int,
        codes: Callable[[], torch.Tensor] | None = None,
    ) -> None:
        self.run = run
        self.task = task
        self.eval_seed = eval_seed
        self.codes = codes
        self.iterations: list[int] = []
        self.returns: list[torch.Tensor] = []
        self.snapshots: dict[int, dict[str, Any]] = {}
        self.mutations: list[tuple[int, list[int]]] = []
        self.started = time.perf_counter()
        self.final: Evaluation | None = None  #: the final evaluation, once :meth:`finish` has run
        self.lineage = Lineage()  #: every slot's origin through the selections so far
        self.code_ids = CodeBook()  #: ids of the codes seen at evaluations (the timeline's ``z``)
        # this iteration's pre-selection: iteration, evaluation, agents and lineage
        self._before: tuple[int, Evaluation, dict[str, Any], Lineage] | None = None
        self._post_phase = "post"  # the phase of the evaluation after this iteration's selection
        self._timeline_checked = False  # rows left from an earlier process at or after this one's are dropped
        self._selections = JSONListWriter(run.path / "selections.json")  # each event serialised once

    def evaluate(self, iteration: int, collector, *, force: bool = False) -> Evaluation | None:
        """Evaluate and log when ``iteration`` is due (or ``force``); returns the evaluation or None.

        Where a selection came first in this iteration, the row is the trained population's, the one the
        selection saw (:meth:`snapshot`), and the evaluation after the selection goes in its ``post/``
        columns (NaN in rows without a selection); the agents kept for the zoo are the trained ones too.
        """
        cfg = self.run.cfg
        before, self._before = self._before, None
        post_phase, self._post_phase = self._post_phase, "post"
        if not (force or iteration % cfg.eval_interval == 0 or iteration == cfg.iterations):
            return None
        with self.run.timed("evaluate"):
            after = evaluate_population(collector, self.task, seed=self.eval_seed)
            selected = before is not None and before[0] == iteration
            evaluation, policy = (before[1], before[2]) if selected else (after, None)
            self.iterations.append(iteration)
            self.returns.append(evaluation.returns)
            self.keep_agents(iteration, collector, policy=policy)
        if selected:
            trained = self._timeline_rows(iteration, "eval", evaluation, before[3], before[2]["codes"])
            self.log_timeline(iteration, trained + self._timeline_rows(iteration, post_phase, after))
        else:
            self.log_timeline(iteration, self._timeline_rows(iteration, "eval", evaluation))
        row = {f"eval/{k}": v for k, v in evaluation.metrics.items()}
        row.update({f"eval/return_agent{i}": r for i, r in enumerate(evaluation.returns.tolist())})
        row.update(
            {
                f"post/{k}": after.metrics.get(k, math.nan) if selected else math.nan
                for k in evaluation.metrics
            }
        )
        self.run.log(iteration, row, file="eval.csv")
        m = evaluation.metrics
        shown = {"median": f"{m['median_return']:.1f}"}
        if "success_rate" in m:
            shown["success"] = f"{m['success_rate']:.1f}"
        if "routes_successful" in m:
            shown["routes"] = m["routes_successful"]
        self.run.set_postfix(**shown)
        return evaluation

    def _timeline_rows(
        self,
        iteration: int,
        phase: str,
        evaluation: Evaluation,
        lineage: Lineage | None = None,
        codes: torch.Tensor | None = None,
    ) -> list[dict[str, Any]]:
        """The timeline rows of ``evaluation``: with ``lineage`` and ``codes`` as given, else as they are now."""
        if codes is None and self.codes is not None:
            codes = self.codes()
        z_ids = None if codes is None else self.code_ids.ids(codes)
        return timeline_rows(
            iteration, phase, evaluation, self.lineage if lineage is None else lineage, z_ids
        )

    def log_timeline(self, iteration: int, rows: list[dict[str, Any]]) -> None:
        """Append ``rows`` to ``timeline.csv``; the first time in a process, rows an earlier one logged at or
        after ``iteration`` are dropped first (a run resumed from before them evaluates them again)."""
        path = self.run.path / TIMELINE
        if not self._timeline_checked:
            drop_rows_after(path, iteration - 1)
            self._timeline_checked = True
        append_rows(path, rows)

    def keep_agents(self, iteration: int, collector, *, policy: dict[str, Any] | None = None) -> Path:
        """Write the agents' weights (and codes) as ``checkpoints/agents/<iteration>.pt`` (see :func:`kept_agents`):
        ``policy`` (with its codes) where given, else the collector's now."""
        if policy is None:
            policy = self._agents_now(collector)
        return self.run.save_stage(f"{AGENTS_DIR}/{iteration:06d}", {"iteration": iteration, **policy})

    def _agents_now(self, collector) -> dict[str, Any]:
        state = {k: v.clone() for k, v in collector.population.state_dict().items()}
        return {"policy": state, "codes": None if self.codes is None else self.codes().clone()}

    def snapshot(self, iteration: int, collector) -> Evaluation:
        """The population's trajectories now, just before a selection: kept for the figures, and the evaluation
        that :meth:`evaluate` logs for this iteration (with these agents) where one is due. Its time counts as
        ``evaluate`` (the selection's own time is the caller's to count)."""
        with self.run.timed("evaluate"):
            evaluation = evaluate_population(collector, self.task, seed=self.eval_seed)
        self.snapshots[iteration] = {
            "positions": evaluation.positions,
            "lengths": evaluation.lengths,
            "mutated": [],
        }
        self._before = (iteration, evaluation, self._agents_now(collector), self.lineage.copy())
        return evaluation

    def record_selection(
        self, event: SelectionRecord, events: list[SelectionRecord], before: Evaluation | None = None
    ) -> None:
        """Log one selection: every event so far to ``selections.json``, a row to ``selections.csv``.

        The row holds ``select/kept``, ``select/mutated``, the event's own ``scalars`` and, from the
        evaluation ``before`` it, the task's own metrics (e.g. the intersection's driving styles). The slots'
        lineage follows the event; an event with ``recall = True`` makes the next evaluation's rows ``recall``.
        """
        iteration, mutated = event.iteration, list(event.mutated)
        self.mutations.append((iteration, mutated))
        self.lineage.apply(event)
        self._post_phase = "recall" if getattr(event, "recall", False) else "post"
        if iteration in self.snapshots:
            self.snapshots[iteration]["mutated"] = mutated
        self._selections.write(events, lambda e: e.to_dict())
        row = {"select/kept": len(event.kept), "select/mutated": len(mutated), **event.scalars}
        if before is not None:
            row.update({f"select/{k}": before.metrics[k] for k in before.task_metrics})
        self.run.log(iteration, row, file="selections.csv")

    def state_dict(self) -> dict[str, Any]:
        return {
            "iterations": self.iterations,
            "returns": self.returns,
            "snapshots": self.snapshots,
            "mutations": self.mutations,
            "lineage": self.lineage.state_dict(),
            "codes": self.code_ids.codes,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved; the timeline rows of evaluations after it are dropped."""
        self.iterations = list(state["iterations"])
        self.returns = list(state["returns"])
        self.snapshots = dict(state["snapshots"])
        self.mutations = [tuple(m) for m in state["mutations"]]
        # checkpoints older than the timeline hold no lineage: their slots start again as initial
        self.lineage = Lineage.from_state(state.get("lineage", {}))
        self.code_ids = CodeBook(state.get("codes"))
        drop_rows_after(self.run.path / TIMELINE, self.iterations[-1] if self.iterations else 0)
        self._timeline_checked = True

    def finish(self, collector, **extra: Any) -> dict[str, Any]:
        """Final evaluation, figures and ``summary.json``; returns the summary."""
        with self.run.timed("evaluate"):
            final = self.final = evaluate_population(collector, self.task, seed=self.eval_seed)
        if self.iterations:
            save_figure(
                plot_reward_curves(
                    torch.tensor(self.iterations),
                    torch.stack(self.returns),
                    mutations=self.mutations,
                    signed_log_scale=True,
                ),
                self.run.figure_path("reward_curves.png"),
            )
        path = self.run.path / TIMELINE
        timeline = read_timeline(path) if path.exists() else []
        if timeline:
            self._timeline_figure(timeline)
        if self.task.figures is not None:
            self.task.figures(final, self.snapshots, self.run.figure_path)
        else:
            self._trajectory_figures(final)
        summary = {
            "task": self.task.name,
            "final": final.metrics,
            "final_returns": final.returns.tolist(),
            "routes": None
            if final.route_classes is None
            else [final.route_name_of(i) for i in range(len(final.returns))],
            "reached_goal": None if final.reached_goal is None else final.reached_goal.tolist(),
            "wall_time_s": time.perf_counter() - self.started,
            "seconds": self.run.timings(),
            "threads": self.run.threads_used,  # gradient-step blocks per torch thread count, per part
            "run_dir": str(self.run.path),
            "commit": source_commit(),  # the code that finished the run (a resumed run may have started earlier)
            **timeline_summary(timeline),  # the trained population's routes: ever found and still held
            # every agent the run evaluated in one grid archive: the QD field's score of a population method
            "run_archive": self._run_archive(timeline),
            **extra,
        }
        self.run.write_json("summary.json", summary)
        print(f"{_final_line(final.metrics)}; run directory: {self.run.path}")
        return summary

    def _run_archive(self, timeline: list[dict[str, Any]]) -> dict[str, float] | None:
        task = self.task
        if not task.archive_metrics or task.arena is None or task.qd_offset is None:
            return None
        return timeline_archive_scores(timeline, task.arena, offset=task.qd_offset)

    def write_zoo(
        self,
        population,
        *,
        z: torch.Tensor | None = None,
        embed: Callable[[Evaluation], torch.Tensor] | None = None,
    ) -> Path:
        """``zoo.pt`` in the run directory: the final agents as a policy zoo (:func:`torchrl_htse.zoo.export_population`),
        with the returns of the final evaluation of :meth:`finish` (made now if it has not run).

        Keyword Args:
            z: the agents' codes (HTSE).
            embed: ``embed(evaluation) -> [N, e]``, the behaviour embedding recorded per agent (HTSE's selection
                embedding); without it the zoo records none.
        """
        final = self.final or evaluate_population(population.collector, self.task, seed=self.eval_seed)
        return export_population(
            population,
            self.run.path / "zoo.pt",
            task=self.task,
            evaluation=final,
            eval_seed=self.eval_seed,
            z=z,
            embedding=None if embed is None else embed(final),
            iteration=self.iterations[-1] if self.iterations else None,
            task_options=self.run.cfg.task_options,
        )

    def _timeline_figure(self, rows: list[dict[str, Any]]) -> Path:
        """``figures/timeline.png``: the timeline's ``rows``, with the selections."""
        selections = sorted({iteration for iteration, _ in self.mutations})
        figure = plot_timeline(rows, selections=selections, title=f"{self.task.name}: agents over training")
        return save_figure(figure, self.run.figure_path("timeline.png"))

    def _trajectory_figures(self, final: Evaluation) -> None:
        background = self.task.draw
        save_figure(
            plot_best_trajectories(background, final.positions, final.returns, k=5, lengths=final.lengths),
            self.run.figure_path("best_trajectories.png"),
        )
        if self.snapshots:
            chosen = sorted(self.snapshots)[-2:]
            titles = {i: f"before selection at {i} (mutated {self.snapshots[i]['mutated']})" for i in chosen}
            save_figure(
                plot_population_snapshots(
                    background,
                    {titles[i]: self.snapshots[i]["positions"] for i in chosen},
                    lengths={titles[i]: self.snapshots[i]["lengths"] for i in chosen},
                ),
                self.run.figure_path("selection_snapshots.png"),
            )


def _final_line(m: dict[str, float]) -> str:
    """``median return -52.1, success 0.60, collisions 0.10, routes 2 (2 among successful agents)``: what the task has."""
    parts = [f"median return {m['median_return']:.1f}"]
    if "success_rate" in m:
        parts.append(f"success {m['success_rate']:.2f}")
    if "collision_rate" in m:
        parts.append(f"collisions {m['collision_rate']:.2f}")
    if "routes" in m:
        among = f" ({m['routes_successful']} among successful agents)" if "routes_successful" in m else ""
        parts.append(f"routes {m['routes']}{among}")
    return ", ".join(parts)
