"""DvD-PPO: a population trained jointly for return and for the volume its behaviours span.

DvD-PPO (Parker-Holder et al., 2020, "Effective Diversity in Population Based Reinforcement Learning")
trains the N agents on the sum of their PPO losses minus ``lambda log det(K)``.

* :class:`DvDLoss`, with :func:`dvd_kernel` and :func:`dvd_log_det`: the diversity term, given to
  :class:`~torchrl_htse.population.PopulationPPO` as ``extra_loss``;
* :class:`DvDBandit`: DvD's Thompson-sampling bandit over values of lambda; :class:`DvDLambda`, lambda for
  each iteration (fixed or by the bandit);
* :class:`DvDConfig`, :func:`make_dvd_population`; :data:`DVD_SELECTION`: what selection means here (none).
"""

from __future__ import annotations

from ._bandit import DvDBandit
from ._loss import DvDLoss, dvd_kernel, dvd_log_det
from ._trainer import DVD_SELECTION, DvDConfig, DvDLambda, make_dvd_population

__all__ = [
    "DVD_SELECTION",
    "DvDBandit",
    "DvDConfig",
    "DvDLambda",
    "DvDLoss",
    "dvd_kernel",
    "dvd_log_det",
    "make_dvd_population",
]
