"""What every population recipe reports: evaluation rows, selection records, figures and the summary."""

from __future__ import annotations

import time
from typing import Any

import torch

from torchrl_htse.envs import NavigationEnv, plot_intersection_speeds, plot_intersection_style
from torchrl_htse.plotting import (
    plot_best_trajectories,
    plot_population_snapshots,
    plot_reward_curves,
    save_figure,
)

from ._evaluation import Evaluation, evaluate_population
from ._factories import INTERSECTION_TASK
from ._run import RecipeRun


class PopulationReport:
    """Evaluations, selection events and final figures of one run, graded the same way for every algorithm.

    * :meth:`evaluate` every ``cfg.eval_interval`` iterations: a deterministic rollout of all agents,
      one ``eval.csv`` row (every metric of :func:`torchrl_htse.metrics.population_metrics` under
      ``eval/``, and each agent's return), the progress bar's median return and route count;
    * :meth:`record_selection`: ``selections.json`` (every event so far) and a ``selections.csv`` row,
      with a snapshot of the population's trajectories just before the selection;
    * :meth:`finish`: final evaluation, the figures and ``summary.json``. Every task gets the reward
      curves with mutations; POINT/MAZE add the best 5 trajectories and the population before the last
      two selections (drawn on the layout), the intersection the ego's speed against time of the best 5
      agents (``speeds.png``, paper Fig. 3c) and one picture per driving style found, of the best agent
      driving it (``style_<name>.png``, Fig. 5). The figures follow the graded task (:attr:`Evaluation.task`).

    Args:
        run: the recipe run.
        env: the evaluation environment (POINT/MAZE: its layout; the intersection's may be any wrapper).
        eval_seed: seed of the evaluation rollouts.
    """

    def __init__(self, run: RecipeRun, env: NavigationEnv | Any, *, eval_seed: int) -> None:
        self.run = run
        self.env = env
        self.eval_seed = eval_seed
        self.iterations: list[int] = []
        self.returns: list[torch.Tensor] = []
        self.snapshots: dict[int, dict[str, Any]] = {}
        self.mutations: list[tuple[int, list[int]]] = []
        self.started = time.perf_counter()

    def evaluate(self, iteration: int, collector, *, force: bool = False) -> Evaluation | None:
        """Evaluate and log when ``iteration`` is due (or ``force``); returns the evaluation or None."""
        cfg = self.run.cfg
        if not (force or iteration % cfg.eval_interval == 0 or iteration == cfg.iterations):
            return None
        evaluation = evaluate_population(collector, seed=self.eval_seed)
        self.iterations.append(iteration)
        self.returns.append(evaluation.returns)
        row = {f"eval/{k}": v for k, v in evaluation.metrics.items()}
        row.update({f"eval/return_agent{i}": r for i, r in enumerate(evaluation.returns.tolist())})
        self.run.log(iteration, row, file="eval.csv")
        self.run.set_postfix(
            median=f"{evaluation.metrics['median_return']:.1f}",
            success=f"{evaluation.metrics['success_rate']:.1f}",
            routes=evaluation.metrics["routes_successful"],
        )
        return evaluation

    def snapshot(self, iteration: int, collector) -> Evaluation:
        """The population's trajectories now (e.g. just before a selection), kept for the figures."""
        evaluation = evaluate_population(collector, seed=self.eval_seed)
        self.snapshots[iteration] = {
            "positions": evaluation.positions,
            "lengths": evaluation.lengths,
            "mutated": [],
        }
        return evaluation

    def record_selection(
        self, iteration: int, kept: list[int], mutated: list[int], events: list[dict], **scalars
    ) -> None:
        """Log one selection: every event so far to ``selections.json``, a row to ``selections.csv``."""
        self.mutations.append((iteration, list(mutated)))
        if iteration in self.snapshots:
            self.snapshots[iteration]["mutated"] = list(mutated)
        self.run.write_json("selections.json", events)
        self.run.log(
            iteration,
            {"select/kept": len(kept), "select/mutated": len(mutated), **scalars},
            file="selections.csv",
        )

    def state_dict(self) -> dict[str, Any]:
        return {
            "iterations": self.iterations,
            "returns": self.returns,
            "snapshots": self.snapshots,
            "mutations": self.mutations,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.iterations = list(state["iterations"])
        self.returns = list(state["returns"])
        self.snapshots = dict(state["snapshots"])
        self.mutations = [tuple(m) for m in state["mutations"]]

    def finish(self, collector, **extra: Any) -> dict[str, Any]:
        """Final evaluation, figures and ``summary.json``; returns the summary."""
        final = evaluate_population(collector, seed=self.eval_seed)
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
        if final.task == "intersection":
            self._intersection_figures(final)
        else:
            self._navigation_figures(final)
        summary = {
            "final": final.metrics,
            "final_returns": final.returns.tolist(),
            "routes": [
                (final.route_names or tuple(self.env.routes))[c] for c in final.route_classes.tolist()
            ],
            "wall_time_s": time.perf_counter() - self.started,
            "run_dir": str(self.run.path),
            **extra,
        }
        self.run.write_json("summary.json", summary)
        m = final.metrics
        collisions = f", collisions {m['collision_rate']:.2f}" if "collision_rate" in m else ""
        print(
            f"median return {m['median_return']:.1f}, success {m['success_rate']:.2f}{collisions}, routes {m['routes']} "
            f"({m['routes_successful']} among successful agents); run directory: {self.run.path}"
        )
        return summary

    def _navigation_figures(self, final: Evaluation) -> None:
        layout = self.env.layout
        save_figure(
            plot_best_trajectories(layout, final.positions, final.returns, k=5, lengths=final.lengths),
            self.run.figure_path("best_trajectories.png"),
        )
        if self.snapshots:
            chosen = sorted(self.snapshots)[-2:]
            panels = {
                f"before selection at {i} (mutated {self.snapshots[i]['mutated']})": self.snapshots[i][
                    "positions"
                ]
                for i in chosen
            }
            lengths = {
                f"before selection at {i} (mutated {self.snapshots[i]['mutated']})": self.snapshots[i][
                    "lengths"
                ]
                for i in chosen
            }
            save_figure(
                plot_population_snapshots(layout, panels, lengths=lengths),
                self.run.figure_path("selection_snapshots.png"),
            )

    def _intersection_figures(self, final: Evaluation) -> None:
        dt = INTERSECTION_TASK["step_length"] * INTERSECTION_TASK["frame_skip"]
        first = final.rollout[:, 0]
        best = final.returns.argsort(descending=True)[:5].tolist()
        labels = [
            f"agent {i}: {final.route_names[final.route_classes[i]]} ({final.returns[i]:.0f})" for i in best
        ]
        save_figure(
            plot_intersection_speeds(first[torch.tensor(best)], dt=dt, labels=labels, title="best agents"),
            self.run.figure_path("speeds.png"),
        )
        for style in final.route_classes.unique().tolist():
            agents = (final.route_classes == style).nonzero().squeeze(-1)
            agent = int(agents[final.returns[agents].argmax()])
            name = final.route_names[style]
            save_figure(
                plot_intersection_style(
                    first[agent], dt=dt, title=f"{name}: agent {agent}, return {final.returns[agent]:.0f}"
                ),
                self.run.figure_path(f"style_{name}.png"),
            )
