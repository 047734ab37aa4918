"""TensorDict key names used across torchrl_htse, in one place.

TorchRL's own keys (``observation``, ``action``, ``("next", "reward")``, ...) are spelled as TorchRL
spells them; the keys below are ours. Every module takes its keys as arguments and defaults to
these names, so a pipeline that uses other names only has to say so once.
"""

from __future__ import annotations

OBSERVATION = "observation"
ACTION = "action"
REWARD = "reward"
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"
NEXT = "next"
ACTION_LOG_PROB = "action_log_prob"

#: Agent position ``[x, y]`` written by every navigation env at every step.
POSITION = "position"
#: Step counter inside the current episode (int64, shape ``[..., 1]``).
STEP_COUNT = "step_count"
#: Latent trajectory code, shape ``[..., d]``.
Z = "z"
#: Deterministic trajectory embedding used by selection, shape ``[..., d]``.
EMBEDDING = "embedding"
#: Scalar quality of a candidate (e.g. an agent's return), shape ``[...]`` or ``[..., 1]``.
QUALITY = "quality"
#: Boolean mask of the candidates kept by a DPP selection.
DPP_SELECTED = "dpp_selected"
#: Position of each candidate in the DPP pick order (0 = first pick), -1 where not picked.
DPP_ORDER = "dpp_order"
#: Index of the population member a sample belongs to.
AGENT = "agent"
#: Mean of the trajectory encoder's posterior q(z | tau), shape ``[..., d]``.
Z_LOC = "z_loc"
#: Standard deviation of the trajectory encoder's posterior q(z | tau), shape ``[..., d]``.
Z_SCALE = "z_scale"
#: Trajectory decoded from ``z`` and ``s_0`` (``s_0, s_1_hat, ..., s_T_hat``), same shape as the observations.
RECONSTRUCTION = "reconstruction"
#: Speed of the agent in m/s, shape ``[..., 1]`` (intersection task).
SPEED = "speed"
#: Whether the agent collided in this step, shape ``[..., 1]`` bool (intersection task).
COLLISION = "collision"
#: Positions ``[x, y]`` of the other vehicles, shape ``[..., cars, 2]`` (intersection task).
TRAFFIC_POSITION = "traffic_position"
#: Which entries of ``traffic_position`` hold a vehicle on the road, shape ``[..., cars]`` bool.
TRAFFIC_MASK = "traffic_mask"
#: Which steps of a collected or evaluated batch are valid (the first episode, or a padded trajectory).
MASK = ("collector", "mask")
#: Trajectory index of each step in a collected batch (TorchRL's collectors write it).
TRAJ_IDS = ("collector", "traj_ids")
