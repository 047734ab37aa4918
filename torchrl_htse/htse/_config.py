"""HTSE's configuration: the population settings plus the data policy, embedding model and selection."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from torchrl_htse._validation import check_non_negative
from torchrl_htse.experiment import PopulationConfig, require_positive, require_positive_ints

from ._meta_controller import SELECTION_RULES, selection_due

#: what can fill the trajectory dataset (:attr:`HTSEConfig.data_policy`)
DATA_POLICIES: tuple[str, ...] = ("novelty", "random")


@dataclass
class HTSEConfig(PopulationConfig):
    """HTSE on top of the population settings (paper Sec. III, defaults of Sec. IV).

    These are the defaults for any task; a task's own (:attr:`~torchrl_htse.tasks.Task.defaults` under
    ``"htse"``, e.g. POINT's GAE lambda 1.0) come in through :meth:`for_task` and the recipes' command line.
    """

    algorithm: ClassVar[str] = "htse"

    data_policy: str = "novelty"
    """what fills the trajectory dataset: ``"novelty"``, the novelty-seeking PPO policy (paper Sec. III-A), or
    ``"random"``, uniformly random actions (an ablation: what the novelty search brings)"""
    data_envs: int = 32
    """environments of the novelty-seeking data policy"""
    data_frames: int = 640_000
    """frames the data policy collects into the trajectory dataset"""
    window: int = 50
    """T, steps of a trajectory window of the embedding model (paper: 50 POINT/MAZE, 30 intersection)"""
    dataset_capacity: int = 20_000
    """most trajectory windows kept"""
    embedding_steps: int = 600
    """gradient steps of the embedding model"""
    embedding_batch: int = 128
    """trajectories per embedding-model batch"""
    embedding_hidden: int = 64
    """LSTM hidden size of encoder and decoder"""
    embedding_lr: float = 1e-3
    """Adam learning rate of the embedding model"""
    z_dim: int = 8
    """d, size of the latent code z (paper: 8)"""
    alpha: float = 2.0
    """weight of the contrastive term (paper: 2; 0: no similarity constraint, an ablation)"""
    temperature: float = 0.07
    """lambda, temperature of the contrastive term (paper: 0.07)"""
    num_keep: int = 5
    """K, agents kept at each selection (paper: N/2)"""
    selection_interval: int = 50
    """M, iterations between selections (paper: 50 POINT, 100 MAZE)"""
    theta: float = 0.5
    """DPP quality-diversity trade-off in [0, 1) (paper: 0.5)"""
    selection: str = "dpp"
    """how a selection chooses the K agents it keeps: ``"dpp"``, greedy MAP of the DPP over (return,
    embedding) (paper Eq. 6-9); the ablations ``"top_return"`` (the K best returns) and ``"random"``"""
    final_iterations: int | None = 0
    """iterations at the end of the run with no selection: the last population trains for return only
    (0: select every M iterations up to the end, as the paper does; None: one interval, M)"""
    elitist: bool = False
    """plus selection: the K agents the previous selection kept compete again as they were then, so a
    route that training lost since can come back (off: the paper's selection among the current agents)"""
    final_recall: bool = False
    """elitist only: after the last iteration, the agents the last selection kept compete with the final
    population once more, and those the DPP picks come back in place of current agents it did not pick;
    nothing is mutated (``MetaController.recall``). The summary and zoo are of that population; the
    trained population's numbers are the last ``eval/`` row, the recalled one's its ``post/`` columns"""
    hold_coef: float = 0.0
    """weight of the hold on kept agents: behaviour cloning (Eq. 3) toward each kept agent's own actions on the
    episode it was selected on, fading to 0 over ``hold_iterations``; PPO otherwise moves an agent off a route
    within a few updates (benchmarks/results/diagnosis_maze). 0: no hold, as in the paper"""
    hold_iterations: int | None = None
    """iterations over which the hold's weight fades from ``hold_coef`` to 0 (None: M, one selection interval)"""
    hold_success: bool = True
    """with a hold: every evaluation between selections also anchors each agent at the task's goal to that
    episode (renewing the hold while it keeps succeeding); tasks without a success test ignore it"""
    hold_kept: bool = True
    """with a hold: every selection anchors the agents it keeps (off: only agents at the goal are held, by
    ``hold_success``; selections then leave the kept agents free to explore)"""
    hold_first_episode: bool = False
    """with a hold and ``hold_success``: an agent that stays at the goal by the same route class stays anchored
    to the episode it first reached it with, and later evaluations only renew the hold's weight (off: each
    evaluation's episode replaces the anchor, so the hold follows a slow drift that can carry an agent off its
    route or style, as a waiting agent on the intersection speeds up until it no longer waits)"""
    keep_successful: bool = False
    """a selection keeps every agent at the task's goal in the evaluation it selects on, beside the K it chooses,
    and mutates only agents short of it (off: the paper's, which mutates all N - K not chosen; on POINT's
    comparison 117 of the 300 agents HTSE's selections mutated were at the goal). Tasks without a success
    test ignore it"""
    exploration_scale: float | None = 1.0
    """initial action-noise scale (pre-tanh) of every new agent: behaviour cloning fits the mean only;
    1.0 is the data policy's initial scale; None keeps the cloned head's"""

    def validate(self) -> None:
        super().validate()
        require_positive_ints(
            self, "data_envs", "data_frames", "window", "dataset_capacity", "embedding_steps", "embedding_batch",
            "embedding_hidden", "z_dim", "num_keep", "selection_interval",
        )  # fmt: skip
        if self.embedding_batch < 3:
            raise ValueError(
                f"embedding_batch must be >= 3 (the contrastive term needs negatives), got {self.embedding_batch}"
            )
        final = self.final_iterations
        if final is not None and (
            not isinstance(final, int) or isinstance(final, bool) or not 0 <= final < self.iterations
        ):
            raise ValueError(
                f"final_iterations must be None or an int in [0, iterations - 1] = [0, {self.iterations - 1}], "
                f"got {final!r}"
            )
        if not self.num_keep < self.num_agents:
            raise ValueError(
                f"num_keep must be in [1, num_agents - 1] = [1, {self.num_agents - 1}], got {self.num_keep}"
            )
        if not 0 <= self.theta < 1:
            raise ValueError(f"theta must be in [0, 1), got {self.theta!r}")
        require_positive(self, "temperature", "embedding_lr")
        check_non_negative("alpha", self.alpha)
        if self.selection not in SELECTION_RULES:
            raise ValueError(f"selection must be one of {list(SELECTION_RULES)}, got {self.selection!r}")
        if self.data_policy not in DATA_POLICIES:
            raise ValueError(f"data_policy must be one of {list(DATA_POLICIES)}, got {self.data_policy!r}")
        check_non_negative("hold_coef", self.hold_coef)
        if self.hold_iterations is not None:
            require_positive_ints(self, "hold_iterations")
        for name in ("hold_success", "hold_kept", "hold_first_episode", "keep_successful"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if self.final_recall and not self.elitist:
            raise ValueError(
                "final_recall needs elitist = True (it recalls the agents the last selection kept), got elitist = False"
            )
        if self.exploration_scale is not None:
            require_positive(self, "exploration_scale")
            if self.max_action_scale is not None and not self.exploration_scale < self.max_action_scale:
                raise ValueError(
                    f"exploration_scale must be < max_action_scale = {self.max_action_scale} (new agents start "
                    f"at it, below the ceiling), got {self.exploration_scale!r}"
                )
        max_steps = self.task.max_steps
        if self.window >= max_steps:
            raise ValueError(
                f"window must be < the task's episode length ({max_steps} steps on {self.env!r}): a window holds "
                f"window + 1 states of one episode, got {self.window}"
            )

    def selects_after(self, iteration: int) -> bool:
        """Whether a DPP selection follows ``iteration`` (1-based): every M iterations, never in the final
        ``final_iterations`` (M if None) nor after the last iteration, so the last population is the one
        reported.

        Examples:
            >>> cfg = HTSEConfig(iterations=300, selection_interval=50, final_iterations=100)
            >>> [i for i in range(1, 301) if cfg.selects_after(i)]
            [50, 100, 150]
            >>> cfg = HTSEConfig(iterations=300, selection_interval=50, final_iterations=None)
            >>> [i for i in range(1, 301) if cfg.selects_after(i)]
            [50, 100, 150, 200]
        """
        final = self.selection_interval if self.final_iterations is None else self.final_iterations
        return selection_due(
            iteration, self.selection_interval, iterations=self.iterations, final_iterations=final
        )

    def recalls_after(self, iteration: int) -> bool:
        """Whether :meth:`MetaController.recall` follows ``iteration``: after the last one, with ``final_recall``.

        Examples:
            >>> cfg = HTSEConfig(iterations=300, elitist=True, final_recall=True)
            >>> [i for i in range(1, 301) if cfg.recalls_after(i)]
            [300]
        """
        return self.final_recall and iteration == self.iterations
