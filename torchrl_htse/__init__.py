"""torchrl_htse: quality-diversity reinforcement learning for TorchRL.

HTSE (hierarchical trajectory-space exploration) and its baselines, as TorchRL pieces that compose:

* :mod:`torchrl_htse.tasks`: one :class:`~torchrl_htse.tasks.Task` per task (POINT, MAZE, the intersection,
  any gymnasium id, any TorchRL env);
* :mod:`torchrl_htse.envs`: the batched simulators of the library's own tasks;
* :mod:`torchrl_htse.dpp`: DPP selection (greedy MAP, the quality-diversity kernel, a module and a transform);
* :mod:`torchrl_htse.modules`, :mod:`torchrl_htse.objectives`, :mod:`torchrl_htse.data`: the trajectory
  embedding model, its loss and its data;
* :mod:`torchrl_htse.collectors`, :mod:`torchrl_htse.population`: N agents collected and trained as one batch;
* :mod:`torchrl_htse.htse`, :mod:`torchrl_htse.baselines`: the method and DvD-PPO / QD-PPO;
* :mod:`torchrl_htse.experiment`: configs, the population factory, evaluation, run directories and reports;
* :mod:`torchrl_htse.study`, :mod:`torchrl_htse.comparison`: many runs over seeds (here or on Ray), their
  statistics, and the comparison of HTSE with its baselines;
* :mod:`torchrl_htse.zoo`: the policies a run found, in one file.
"""

from __future__ import annotations

__version__ = "0.1.0.dev0"
