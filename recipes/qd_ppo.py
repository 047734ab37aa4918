"""QD-PPO: QD-RL's mix of quality and diversity (Cideron et al., 2020), with PPO as the learner.

1. N agents start from fresh random policies (HTSE's architecture, HTSE's PPO settings), a random
   half valued by a shared quality critic, the other half by a shared diversity critic;
2. every iteration the quality half trains on the task reward, the diversity half on a novelty
   reward: the mean distance of each episode's final position to its k nearest neighbours in an
   archive of past final positions (all agents' episodes join the archive);
3. after every iteration, every agent is evaluated and joins the pool of all agents seen so far; the
   N first on the Pareto fronts of (return, novelty) become the population (slots whose agent was
   not selected receive an earlier one), and the halves are drawn afresh.

    python recipes/qd_ppo.py --help
    python recipes/qd_ppo.py --env maze --iterations 100
    python recipes/qd_ppo.py --env intersection
    python recipes/qd_ppo.py --resume runs/qd_ppo_point-<time>

``--env`` is any task (point, maze, intersection, a registered one or ``gym:<id>``), graded as HTSE is.

Writes ``runs/qd_ppo_<env>-<time>/``: config.json, metrics.csv (per iteration, with the novelty
reward's ``train/novelty_mean`` and ``train/archive_size``), eval.csv (per evaluation),
selections.json/.csv (per selection: the pool ids selected, the slots kept and replaced, each
selected agent's return and novelty, the next halves), checkpoints/, figures/, summary.json.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchrl_htse.baselines.qd import QD_SELECTION, ParetoSelection, QDConfig, make_qd_population
from torchrl_htse.experiment import PopulationReport, RecipeRun, parse_config, seed_everything


@dataclass
class Config(QDConfig):
    """QD-PPO with HTSE's population and PPO settings (N = 10: 5 quality, 5 diversity agents)."""


def main(cfg: Config) -> dict:
    with RecipeRun(cfg, "qd_ppo") as run:
        cfg = run.cfg  # the saved config when resuming
        seed_everything(cfg.seed)
        torch.set_num_threads(1)  # collection: small networks between physics calls, one thread is fastest
        resumed = run.resume_state()

        # 1. N fresh agents on two shared critics: quality (task reward) and diversity (novelty reward)
        population = make_qd_population(cfg)
        selection = ParetoSelection(cfg, population)  # outcome archive and pool of every agent seen
        report = PopulationReport(run, cfg.task, eval_seed=cfg.seed + 1)
        first = run.restore(resumed, population=population, selection=selection, report=report)

        for iteration, batch in run.iterations(population.collector, first):
            # 2. the diversity half is rewarded for final positions far from the archive's
            novelty = selection.novelty_reward(batch)
            population.ppo.set_lr(cfg.learning_rate(iteration))  # constant, or annealed (--anneal-lr)
            with run.timed("update", threads=cfg.training_threads()):  # gradient steps split across cores
                stats = population.ppo.update(batch)
            population.collector.update_policy_weights_()
            train = {f"train/{k}": v.nanmean().item() for k, v in stats.items()}
            run.log(iteration, {**train, "train/lr": population.ppo.lr, **novelty})
            # 3. Pareto selection over all agents seen on (return, novelty); new halves
            before = report.snapshot(iteration, population.collector)  # every agent evaluated (timed as such)
            with run.timed("selection"):
                event = selection.select(iteration, before)
                report.record_selection(event, selection.events, before)
            report.evaluate(iteration, population.collector)
            run.checkpoint(iteration, population=population, selection=selection, report=report)

        summary = report.finish(
            population.collector, selection=QD_SELECTION, selections=len(selection.events)
        )
        report.write_zoo(population)  # the policies found: torchrl_htse.zoo
        population.collector.shutdown()
    return summary


if __name__ == "__main__":
    main(parse_config(Config))
