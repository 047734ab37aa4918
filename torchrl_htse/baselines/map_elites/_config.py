"""MAP-Elites' settings on top of the population's."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

from torchrl_htse.experiment import PopulationConfig, require_positive, require_positive_ints

EMITTERS: tuple[str, ...] = ("iso_line", "gaussian")


@dataclass
class MapElitesConfig(PopulationConfig):
    """MAP-Elites with pyribs over the population's policy networks, at the population's frame budget.

    A generation evaluates ``solutions_per_generation`` policies (default ``num_agents * envs_per_agent``: the
    batch the PPO methods step), one deterministic episode each; the run stops once it has used ``frames``
    environment steps (default ``iterations * frames_per_iteration``: the PPO methods' budget). ``iterations``
    and ``steps_per_iteration`` only set that default.

    A task's ``defaults["map_elites"]`` (over its ``"population"`` entry) sets this recipe's defaults there, as
    equal tuning's pick of its emitter's knob would.
    """

    algorithm: ClassVar[str] = "map_elites"

    emitter: Literal["iso_line", "gaussian"] = "iso_line"
    """pyribs emitter: iso_line (Vassiliades and Mouret's iso+line variation) or gaussian"""
    iso_sigma: float = 0.005
    """iso_line: scale of the isotropic Gaussian noise (QDax's MAP-Elites default)"""
    line_sigma: float = 0.05
    """iso_line: scale of the step along the line between two elites (QDax's default)"""
    sigma: float = 0.02
    """gaussian: scale of the Gaussian noise added to an elite"""
    solutions_per_generation: int | None = None
    """policies evaluated per generation (default num_agents * envs_per_agent)"""
    archive_cells: int = 32
    """cells of the grid archive along each descriptor dimension (32 x 32 = 1,024, QDax's archive size)"""
    frames: int | None = None
    """environment steps of the whole run (default iterations * frames_per_iteration, the PPO methods' budget)"""

    def validate(self) -> None:
        super().validate()
        if self.emitter not in EMITTERS:
            raise ValueError(f"emitter must be one of {EMITTERS}, got {self.emitter!r}")
        require_positive(self, "iso_sigma", "line_sigma", "sigma")
        require_positive_ints(self, "archive_cells")
        require_positive_ints(self, "solutions_per_generation", "frames", allow_none=True)
        if self.task.arena is None:
            raise ValueError(
                f"env: MAP-Elites needs a task with a descriptor box (Task.arena) for its grid archive; "
                f"{self.task.name!r} has none"
            )

    @property
    def batch(self) -> int:
        """Policies evaluated per generation."""
        return self.solutions_per_generation or self.num_agents * self.envs_per_agent

    @property
    def frame_budget(self) -> int:
        """Environment steps of the whole run."""
        return self.frames or self.iterations * self.frames_per_iteration
