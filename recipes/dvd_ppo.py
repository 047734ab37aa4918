"""DvD-PPO: a population trained jointly for return and for the volume its behaviours span (Parker-Holder et al., 2020).

1. N agents start from fresh random policies (HTSE's architecture, HTSE's PPO settings);
2. every iteration all agents train together on the sum of their PPO losses minus
   lambda * log det(K), K an RBF kernel over the agents' deterministic actions on 20 shared states
   drawn from the population's batch (``DvDLoss``);
3. lambda is 0.01 (the HTSE paper's choice for this baseline), or, with ``--adaptive-lambda``,
   chosen every iteration by DvD's Thompson-sampling bandit over {0, 0.5}, rewarded when the best
   agent's return improves;
4. there is no selection: every agent is kept for the whole run.

    python recipes/dvd_ppo.py --help
    python recipes/dvd_ppo.py --env maze --iterations 100
    python recipes/dvd_ppo.py --env intersection
    python recipes/dvd_ppo.py --adaptive-lambda
    python recipes/dvd_ppo.py --resume runs/dvd_ppo_point-<time>

``--env`` is any task (point, maze, intersection, a registered one or ``gym:<id>``), graded as HTSE is.

Writes ``runs/dvd_ppo_<env>-<time>/``: config.json, metrics.csv (per iteration, with
``train/dvd_lambda``, ``train/log_det``, ``train/kernel_mean``), eval.csv (per evaluation),
checkpoints/, figures/, summary.json (whose ``selection`` says that there is none).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchrl_htse.baselines.dvd import DVD_SELECTION, DvDConfig, DvDLambda, make_dvd_population
from torchrl_htse.experiment import PopulationReport, RecipeRun, parse_config, seed_everything


@dataclass
class Config(DvDConfig):
    """DvD-PPO with HTSE's population and PPO settings (N = 10) and the HTSE paper's lambda = 0.01."""


def main(cfg: Config) -> dict:
    with RecipeRun(cfg, "dvd_ppo") as run:
        cfg = run.cfg  # the saved config when resuming
        seed_everything(cfg.seed)
        torch.set_num_threads(1)  # collection: small networks between physics calls, one thread is fastest
        resumed = run.resume_state()

        # 1. N fresh agents; their PPO update carries DvD's term -lambda log det(K)
        population, dvd = make_dvd_population(cfg)
        schedule = DvDLambda(cfg, eval_seed=cfg.seed + 1)  # lambda fixed, or DvD's bandit
        report = PopulationReport(run, cfg.task, eval_seed=cfg.seed + 1)
        first = run.restore(resumed, population=population, schedule=schedule, report=report)

        # 2-3. train all agents jointly with this iteration's lambda; the bandit learns from the best return
        for iteration, batch in run.iterations(population.collector, first):
            dvd.coef = schedule.sample()
            population.ppo.set_lr(cfg.learning_rate(iteration))  # constant, or annealed (--anneal-lr)
            with run.timed("update", threads=cfg.training_threads()):  # gradient steps split across cores
                stats = population.ppo.update(batch)
            population.collector.update_policy_weights_()
            run.log(
                iteration,
                {
                    **{f"train/{k}": v.nanmean().item() for k, v in stats.items()},
                    "train/dvd_lambda": dvd.coef,
                    "train/lr": population.ppo.lr,
                },
            )
            evaluation = report.evaluate(iteration, population.collector)
            schedule.update(population.collector, evaluation)
            run.checkpoint(iteration, population=population, schedule=schedule, report=report)

        # 4. no selection: the final population is the one trained from the start
        summary = report.finish(
            population.collector, selection=DVD_SELECTION, lambda_arms_played=schedule.arm_counts()
        )
        report.write_zoo(population)  # the policies found: torchrl_htse.zoo
        population.collector.shutdown()
    return summary


if __name__ == "__main__":
    main(parse_config(Config))
