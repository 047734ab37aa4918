"""MAP-Elites (Mouret and Clune, 2015) from pyribs, over the population's policy networks.

The QD field's reference baseline: a grid archive over the task's descriptor box keeps, in each cell, the
best policy whose final behaviour falls in it; every generation an emitter (pyribs' iso+line emitter, or a
Gaussian one) perturbs elites drawn from the archive, and the whole batch of new policies is evaluated at
once on the task's batched environment, one deterministic episode each. The policies are the networks the
PPO methods train (:func:`~torchrl_htse.experiment.make_policy_nets`) and the run gets the same frames.

* :class:`MapElitesConfig`: the emitter, its sigmas, the archive and the frame budget;
* :class:`PolicyEvaluator`: flat parameter vectors in, graded episodes out (one vmapped policy call per step);
* :func:`make_scheduler`: pyribs' archive, emitter and scheduler for a config.

Needs pyribs, the extra ``[qd]``.
"""

from __future__ import annotations

from ._config import MapElitesConfig
from ._evaluator import PolicyEvaluator, final_behaviour
from ._scheduler import archive_stats, make_scheduler

__all__ = ["MapElitesConfig", "PolicyEvaluator", "archive_stats", "final_behaviour", "make_scheduler"]
