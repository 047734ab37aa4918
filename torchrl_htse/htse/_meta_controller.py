"""The HTSE meta controller (paper Sec. III-B, Fig. 2): initialise agents from sampled z, select with a DPP, mutate."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_htse._keys import MASK, NEXT, OBSERVATION, POSITION
from torchrl_htse._validation import check_positive_int
from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.dpp import select
from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor
from torchrl_htse.population import PopulationPPO, TrajectoryHold, rollout_returns


def evaluation_states(
    rollout: TensorDictBase, observation_key=OBSERVATION
) -> tuple[torch.Tensor, torch.Tensor]:
    """States ``s_0..s_L`` of each agent's first evaluation episode, padded after its end.

    Args:
        rollout: an evaluation rollout ``[N, E, T]`` (one env per agent is used: ``E`` index 0), with the
            ``("collector", "mask")`` entry of :meth:`PopulationCollector.evaluate`.

    Returns:
        ``(states [N, T + 1, F], lengths [N])``: ``states[i, :lengths[i]]`` is the episode, and the steps after it
        repeat its last state (an agent that finished stays where it ended).

    Examples:
        >>> from tensordict import TensorDict
        >>> obs = torch.arange(4.0).view(1, 1, 4, 1)
        >>> mask = torch.tensor([True, True, False, False]).view(1, 1, 4)
        >>> td = TensorDict({"observation": obs, ("next", "observation"): obs + 1, ("collector", "mask"): mask}, [1, 1, 4])
        >>> states, lengths = evaluation_states(td)
        >>> states[0, :, 0].tolist(), lengths.tolist()
        ([0.0, 1.0, 2.0, 2.0, 2.0], [3])
    """
    rollout = rollout[:, 0] if rollout.batch_dims == 3 else rollout
    obs = rollout.get(observation_key)  # [N, T, F]
    next_obs = rollout.get((NEXT, observation_key))
    n, t = rollout.batch_size
    mask = (
        rollout.get(MASK) if MASK in rollout.keys(include_nested=True) else torch.ones(n, t, dtype=torch.bool)
    )
    steps = mask.sum(-1)  # valid transitions per agent
    if (steps < 1).any():
        raise ValueError("rollout: every agent needs at least one valid step in ('collector', 'mask')")
    states = torch.cat([obs, next_obs[:, -1:]], 1)  # [N, T + 1, F]
    last = next_obs[torch.arange(n), steps - 1]  # state after the last valid transition
    states[torch.arange(n), steps] = last
    lengths = steps + 1
    after = torch.arange(t + 1)[None] >= lengths[:, None]
    states = torch.where(after[..., None], last[:, None], states)
    return states, lengths


def trajectory_embedding(vae: TrajectoryVAE, states: torch.Tensor, window: int) -> torch.Tensor:
    """Unit-length embedding of whole trajectories ``[N, L, F]`` from the VAE's windows of ``window + 1`` states.

    The trajectory is cut into consecutive windows ``s_0..s_T, s_T..s_2T, ...`` (the last one padded by
    repeating the final state), each embedded by the encoder mean; their concatenation, normalised to unit
    length, is the embedding used by selection. Cosine similarity of two such vectors compares the
    trajectories segment by segment, so order and timing count, as in the paper's trajectory distance.

    Examples:
        >>> vae = TrajectoryVAE.from_dims(observation_dim=6, hidden_size=8)
        >>> e = trajectory_embedding(vae, torch.randn(3, 201, 6), window=50)
        >>> e.shape, torch.allclose(e.norm(dim=-1), torch.ones(3))
        (torch.Size([3, 32]), True)
    """
    n, length, f = states.shape
    check_positive_int("window", window)
    num_windows = max(1, math.ceil((length - 1) / window))
    padded_length = num_windows * window + 1
    if padded_length > length:
        states = torch.cat([states, states[:, -1:].expand(n, padded_length - length, f)], 1)
    starts = torch.arange(num_windows) * window
    index = starts[:, None] + torch.arange(window + 1)[None]  # [W, T + 1]
    windows = states[:, index]  # [N, W, T + 1, F]
    with torch.no_grad():
        z = vae.embed(windows.reshape(n * num_windows, window + 1, f))
    return torch.nn.functional.normalize(z.reshape(n, -1), dim=-1)


def selection_due(
    iteration: int, interval: int, *, iterations: int | None = None, final_iterations: int = 0
) -> bool:
    """HTSE's selection schedule: whether a selection follows ``iteration`` (1-based count of finished
    iterations): every ``interval`` iterations (the paper's M) and, in a run of ``iterations``, never in its
    last ``final_iterations`` nor after its last one (the last population is the one reported).

    Examples:
        >>> [i for i in range(1, 11) if selection_due(i, 3)]
        [3, 6, 9]
        >>> [i for i in range(1, 301) if selection_due(i, 50, iterations=300, final_iterations=100)]
        [50, 100, 150]
    """
    if iteration < 1 or iteration % interval:
        return False
    return iterations is None or iteration + final_iterations < iterations


#: how a selection chooses the agents it keeps: the paper's DPP over (return, embedding), or, for the
#: ablations that measure what the DPP brings, the best returns or agents drawn at random
SELECTION_RULES: tuple[str, ...] = ("dpp", "top_return", "random")


def choose_kept(
    rule: str,
    returns: torch.Tensor,
    embedding: torch.Tensor,
    k: int,
    theta: float,
    generator: torch.Generator,
) -> tuple[list[int], float]:
    """The ``k`` candidates a selection keeps, in pick order, and the DPP's ``log det`` of them (NaN for the
    rules that use no DPP).

    * ``"dpp"``: greedy MAP inference of the DPP over returns and embeddings, Eq. (6)-(9)
      (:func:`torchrl_htse.dpp.select`);
    * ``"top_return"``: the ``k`` best returns (ties by index), embeddings unused;
    * ``"random"``: ``k`` candidates drawn uniformly without replacement from ``generator``.

    Examples:
        >>> returns = torch.tensor([3.0, 2.9, 0.0])
        >>> embedding = torch.tensor([[1.0, 0.0], [1.0, 0.01], [0.0, 1.0]])  # 0 and 1 nearly the same
        >>> choose_kept("dpp", returns, embedding, 2, 0.5, torch.Generator())[0]
        [0, 2]
        >>> choose_kept("top_return", returns, embedding, 2, 0.5, torch.Generator())
        ([0, 1], nan)
        >>> sorted(choose_kept("random", returns, embedding, 3, 0.5, torch.Generator())[0])
        [0, 1, 2]
    """
    if rule == "dpp":
        result = select(returns, embedding, k, theta)
        return result.index.tolist(), float(result.log_det)
    if rule == "top_return":
        return torch.argsort(returns, descending=True, stable=True)[:k].tolist(), float("nan")
    if rule == "random":
        return torch.randperm(returns.shape[0], generator=generator)[:k].tolist(), float("nan")
    raise ValueError(f"selection must be one of {list(SELECTION_RULES)}, got {rule!r}")


def restoration_slots(free: list[int], origins: list[int]) -> list[int]:
    """The slots that earlier agents come back into: their own where it is free, else the first free ones.

    An agent's own slot has the evaluation start it was measured on (each slot of the evaluation
    environment has its own start, the same at every selection), so there it does again what won it the
    selection.

    Args:
        free: the slots not kept by this selection, ascending.
        origins: the slot each returning agent was in when it was kept, one per agent (may repeat).

    Returns:
        One slot per returning agent, in the order of ``origins``, all distinct and in ``free``.

    Examples:
        >>> restoration_slots([1, 2, 4], origins=[4, 0])  # 4 is free; 0 is kept, so the first free slot
        [4, 1]
        >>> restoration_slots([1, 2, 4], origins=[2, 2])  # two from the same slot
        [2, 1]
    """
    if len(origins) > len(free):
        raise ValueError(f"origins: {len(origins)} agents come back, but only {len(free)} slots are free")
    slots: list[int | None] = [
        o if o in free and o not in origins[:k] else None for k, o in enumerate(origins)
    ]
    spare = iter(s for s in free if s not in slots)
    return [s if s is not None else next(spare) for s in slots]


@dataclass
class SelectionEvent:
    """One selection-and-mutation step, as recorded in the run directory."""

    iteration: int
    kept: list[int]
    mutated: list[int]
    returns: list[float]
    embeddings: list[list[float]]
    route_classes: list[int] | None
    log_det: float
    new_z: dict[int, list[float]] = field(default_factory=dict)
    #: elitist selection: slot -> ``[iteration, slot]`` of the earlier selection whose kept agent it received
    restored: dict[int, list[int]] = field(default_factory=dict)
    #: elitist selection: the returns of the earlier kept agents that were candidates too
    elite_returns: list[float] = field(default_factory=list)
    #: a final recall (:meth:`MetaController.recall`): nothing mutated, earlier kept agents brought back
    recall: bool = False
    #: ``keep_successful``: the agents in ``kept`` that the rule did not choose, kept for being at the goal
    protected: list[int] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["new_z"] = {str(k): v for k, v in self.new_z.items()}
        out["restored"] = {str(k): v for k, v in self.restored.items()}
        return out

    @classmethod
    def from_dict(cls, state: dict[str, Any]) -> SelectionEvent:
        """The event :meth:`to_dict` wrote (JSON keys back to slot numbers)."""
        return cls(
            **{
                **state,
                "new_z": {int(k): v for k, v in state["new_z"].items()},
                "restored": {int(k): v for k, v in state.get("restored", {}).items()},
            }
        )

    @property
    def scalars(self) -> dict[str, float]:
        """The ``select/`` columns of ``selections.csv``: the log-determinant of the kept set's kernel and how
        many slots received an earlier kept agent (elitist selection; 0 otherwise)."""
        return {"select/log_det": self.log_det, "select/restored": float(len(self.restored))}


@dataclass
class KeptAgent:
    """An agent as a selection kept it: its weights, code and what that selection measured of it."""

    actor: TensorDictBase
    critic: TensorDictBase | None
    z: torch.Tensor
    ret: float
    embedding: torch.Tensor
    iteration: int
    slot: int
    #: its anchored episode (:meth:`TrajectoryHold.anchor_of`), where the controller holds kept agents
    anchor: dict[str, Any] | None = None


class MetaController:
    """Initialises, selects and mutates the population of HTSE (paper Sec. III-B, Fig. 2).

    * :meth:`initialize`: samples ``z_1..z_N ~ N(0, I)`` and makes agent ``i`` the z-aligned policy with
      ``z_i`` fixed (the weights of ``pi_psi`` are copied, :meth:`ZConditionedActor.clone_with_fixed_z`).
    * :meth:`select_and_mutate`: rolls every agent out deterministically, embeds the trajectories
      (:func:`trajectory_embedding`), keeps ``num_keep`` agents chosen by DPP greedy MAP inference over
      (return, embedding) with :func:`torchrl_htse.dpp.select`, Eq. (6)-(9), and mutates the others: new
      ``z``, actor re-initialised from the z-aligned policy, critic and optimiser state reset.
    * :meth:`select`: the same from an evaluation the caller made (the
      :class:`~torchrl_htse.experiment.Selector` protocol, shared with QD-PPO's Pareto selection);
    * :meth:`step`: call once per training iteration; selects every ``interval`` iterations;
    * :meth:`recall` (elitist only): a last selection with no mutation, bringing back earlier kept agents.

    With ``elitist=True`` the selection is a "plus" selection, (mu + lambda) in evolution-strategy terms:
    the K agents kept by the previous selection, as they were then (weights, critic, code, and the return
    and embedding measured then, on the same evaluation starts), are candidates next to the current N,
    so the DPP picks K of N + K. A kept agent that training has since moved off a good route comes back
    in a slot that would otherwise be mutated: its own where free, so it is evaluated from the start it
    was measured on (:func:`restoration_slots`). Off by default (the paper selects among the current agents).

    With a ``hold`` (:class:`~torchrl_htse.population.TrajectoryHold`, the PPO learner's regularizer), every
    selection anchors each kept agent to the episode it was selected on (a returning one to its own from when
    it was kept) and releases the mutated ones, so that PPO keeps the kept agents near what they were kept
    for while the hold lasts; with ``hold_success``, :meth:`observe` also anchors every agent that reaches the
    task's goal at an evaluation between selections. Off by default (not in the paper). By default each such
    evaluation's episode replaces the agent's anchor, so the hold follows a slow drift, evaluation after
    evaluation, that can carry an agent off its route or style (on the intersection a waiting agent speeds up
    until it no longer waits); with ``hold_first_episode=True`` an agent that stays at the goal by the same
    route class stays anchored to the episode it first reached it with, and later evaluations only renew the
    hold's weight.

    With ``keep_successful=True`` a selection also keeps, beyond the K it chooses, every agent at the task's goal
    in the evaluation it selects on: only agents short of the goal are mutated (or receive a returning elite).
    The paper's selection mutates all N - K not chosen, at the goal or not, so an agent at the goal that
    duplicates a kept one's route is replaced by a fresh one that may never find a way. Off by default.

    Args:
        z_actor: the trained z-aligned policy pi_psi(s, z).
        vae: the trained trajectory VAE (its encoder mean embeds trajectories).
        collector: the population collector (its agents are replaced in place).
        ppo: the population PPO learner (critic and optimiser state are reset for mutated agents).

    Keyword Args:
        num_keep: ``K``, agents kept at each selection (paper: N / 2).
        interval: ``M``, iterations between selections (paper: 50 POINT, 100 MAZE).
        theta: DPP quality-diversity trade-off in ``[0, 1)`` (paper: 0.5).
        window: the VAE's window ``T`` (paper: 50).
        route_class: optional map from positions ``[N, T, 2]`` to route classes, recorded in the events.
        eval_seed: seed of the evaluation rollouts (the same starts at every selection).
        eval_steps: the most steps of those rollouts; ``None`` leaves it to the collector (its
            ``eval_steps``, else the evaluation env's ``max_steps``).
        generator: random generator of the ``z`` samples.
        exploration_scale: initial action-noise scale of every (re)initialised agent, see
            :meth:`ZConditionedActor.clone_with_fixed_z`; ``None`` keeps the cloned head's scale.
        elitist: the agents kept by the previous selection compete again, as they were then (see above).
        hold: holds kept agents near their selected episodes (see above); ``None``: no hold.
        hold_success: with a ``hold``, :meth:`observe` anchors agents at the goal too.
        hold_kept: with a ``hold``, a selection anchors the agents it keeps (off: only :meth:`observe`'s
            anchors, which kept and returning agents keep).
        hold_first_episode: with ``hold_success``, an agent still at the goal by the route class it is
            anchored to keeps its episode, and the evaluation only renews the weight (see above).
        selection: how the kept agents are chosen, one of :data:`SELECTION_RULES` (:func:`choose_kept`):
            ``"dpp"`` is the paper's; the others are ablations.
        keep_successful: a selection keeps every agent at the goal too (see above); a selection made without
            the evaluation's ``reached_goal`` (a task with no success test) keeps only the K it chooses.
    """

    def __init__(
        self,
        z_actor: ZConditionedActor,
        vae: TrajectoryVAE,
        collector: PopulationCollector,
        ppo: PopulationPPO,
        *,
        num_keep: int,
        interval: int,
        theta: float = 0.5,
        window: int = 50,
        route_class: Callable[[torch.Tensor], torch.Tensor] | None = None,
        eval_seed: int = 0,
        eval_steps: int | None = None,
        generator: torch.Generator | None = None,
        exploration_scale: float | None = None,
        elitist: bool = False,
        hold: TrajectoryHold | None = None,
        hold_success: bool = False,
        hold_kept: bool = True,
        hold_first_episode: bool = False,
        selection: str = "dpp",
        keep_successful: bool = False,
    ) -> None:
        n = collector.num_agents
        if selection not in SELECTION_RULES:
            raise ValueError(f"selection must be one of {list(SELECTION_RULES)}, got {selection!r}")
        if ppo.num_agents != n:
            raise ValueError(f"ppo: trains {ppo.num_agents} agents, the collector holds {n}; they must match")
        if not isinstance(num_keep, int) or not 1 <= num_keep <= n:
            raise ValueError(f"num_keep must be an int in [1, {n}], got {num_keep!r}")
        check_positive_int("interval", interval)
        if not 0 <= theta < 1:
            raise ValueError(f"theta must be in [0, 1), got {theta!r}")
        if not isinstance(elitist, bool):
            raise ValueError(f"elitist must be a bool, got {elitist!r}")
        if hold is not None and not isinstance(hold, TrajectoryHold):
            raise ValueError(f"hold must be a TrajectoryHold or None, got {type(hold).__name__}")
        if hold is not None and hold.num_agents != n:
            raise ValueError(f"hold: holds {hold.num_agents} agents, the collector {n}; they must match")
        for name, flag in (
            ("hold_success", hold_success),
            ("hold_kept", hold_kept),
            ("hold_first_episode", hold_first_episode),
            ("keep_successful", keep_successful),
        ):
            if not isinstance(flag, bool):
                raise ValueError(f"{name} must be a bool, got {flag!r}")
        if elitist and ppo.critic_population is None:
            raise ValueError("elitist: needs one critic per agent (a kept agent comes back with its critic)")
        self.z_actor = z_actor
        self.vae = vae
        self.collector = collector
        self.ppo = ppo
        self.num_agents = n
        self.num_keep = num_keep
        self.interval = interval
        self.theta = float(theta)
        self.window = window
        self.route_class = route_class
        self.eval_seed = eval_seed
        self.eval_steps = None if eval_steps is None else check_positive_int("eval_steps", eval_steps)
        self.generator = generator if generator is not None else torch.Generator().manual_seed(0)
        self.exploration_scale = exploration_scale
        self.elitist = elitist
        self.hold = hold
        self.hold_success = hold_success
        self.hold_kept = hold_kept
        self.hold_first_episode = hold_first_episode
        self.selection = selection
        self.keep_successful = keep_successful
        #: the draws of ``selection="random"``, apart from the codes' so that the codes stay those of the DPP run
        self.selection_generator = torch.Generator().manual_seed(self.generator.initial_seed() + 1)
        self.z = torch.zeros(n, z_actor.z_dim)
        self.events: list[SelectionEvent] = []
        self.kept: list[KeptAgent] = []  #: the agents the last selection kept (elitist selection only)

    def sample_z(self, count: int) -> torch.Tensor:
        """``count`` codes ``z ~ N(0, I)`` from the controller's generator."""
        return torch.randn(count, self.z_actor.z_dim, generator=self.generator)

    def assign(self, agent: int, z: torch.Tensor) -> None:
        """Make ``agent`` the z-aligned policy with ``z`` fixed, with a fresh critic and optimiser state."""
        self.z[agent] = z
        self.collector.set_agent(agent, self.agent_from_z(z))
        self.ppo.reset_agent(agent)

    def agent_from_z(self, z: torch.Tensor):
        """The z-aligned policy with ``z`` fixed: a new agent (:meth:`ZConditionedActor.clone_with_fixed_z`)."""
        return self.z_actor.clone_with_fixed_z(z, exploration_scale=self.exploration_scale)

    def initialize(self) -> torch.Tensor:
        """Give every agent its own ``z_i ~ N(0, I)``; returns the codes ``[N, d]``."""
        for agent, z in enumerate(self.sample_z(self.num_agents)):
            self.assign(agent, z)
        return self.z.clone()

    def evaluate(self) -> tuple[TensorDictBase, torch.Tensor]:
        """Deterministic rollout of every agent and its return ``[N]``."""
        rollout = self.collector.evaluate(self.eval_steps, seed=self.eval_seed)
        return rollout, rollout_returns(rollout)[:, 0]

    def embed(self, rollout: TensorDictBase) -> torch.Tensor:
        """The selection's embedding ``[N, e]`` of every agent's trajectory in an evaluation rollout ``[N, E, T]``."""
        states, _ = evaluation_states(rollout, self.z_actor.observation_key)
        return trajectory_embedding(self.vae, states, self.window)

    def select_and_mutate(
        self,
        iteration: int,
        rollout: TensorDictBase | None = None,
        route_classes: torch.Tensor | None = None,
        *,
        mutate: bool = True,
        reached_goal: torch.Tensor | None = None,
    ) -> SelectionEvent:
        """One selection (Eq. (6)-(9)) and mutation of the ``N - K`` agents not chosen.

        Args:
            iteration: the training iteration, recorded in the event.
            rollout: a deterministic evaluation rollout of the current agents
                (:meth:`PopulationCollector.evaluate`); made here when omitted.
            route_classes: the agents' route classes in that rollout, recorded in the event; by default
                computed with ``route_class`` from the positions (if the controller has one).

        Keyword Args:
            mutate: ``False`` leaves the agents not chosen as they are, except where a chosen earlier agent
                comes back (elitist selection): :meth:`recall`.
            reached_goal: ``[N]`` bool, which agents ended that rollout at the task's goal; with
                ``keep_successful`` those the DPP did not choose are kept too (``event.protected``), and
                earlier kept agents come back only into the slots left.
        """
        if rollout is None:
            rollout, returns = self.evaluate()
        else:
            returns = rollout_returns(rollout)[:, 0]
        embedding = self.embed(rollout)
        elites = self.kept if self.elitist else []
        candidates_returns = torch.cat([returns, torch.tensor([e.ret for e in elites], dtype=returns.dtype)])
        candidates_embedding = torch.cat([embedding, *(e.embedding[None].to(embedding) for e in elites)])
        chosen, log_det = choose_kept(
            self.selection,
            candidates_returns,
            candidates_embedding,
            self.num_keep,
            self.theta,
            self.selection_generator,
        )
        kept = sorted(i for i in chosen if i < self.num_agents)
        protected = self._protected(kept, reached_goal)
        kept = sorted(kept + protected)
        free = [i for i in range(self.num_agents) if i not in set(kept)]
        back = [elites[i - self.num_agents] for i in chosen if i >= self.num_agents][: len(free)]
        restored = dict(zip(restoration_slots(free, [e.slot for e in back]), back))
        mutated = [i for i in free if i not in restored] if mutate else []
        routes = None if route_classes is None else torch.as_tensor(route_classes).tolist()
        if routes is None and self.route_class is not None:
            positions = rollout[:, 0].get((NEXT, POSITION))
            routes = self.route_class(positions).tolist()
        for slot, elite in restored.items():
            self.restore(slot, elite)
        new_z = self.sample_z(len(mutated))
        for agent, z in zip(mutated, new_z):
            self.assign(agent, z)
        if self.hold is not None:
            self._anchor_selected(iteration, rollout, kept, restored, mutated)
        if self.elitist:
            current = {i: (float(returns[i]), embedding[i], iteration, i) for i in kept}
            current.update({s: (e.ret, e.embedding, e.iteration, e.slot) for s, e in restored.items()})
            self.kept = [self._kept_agent(s, *current[s]) for s in sorted(current)]
        event = SelectionEvent(
            iteration=iteration,
            kept=kept,
            mutated=mutated,
            returns=returns.tolist(),
            embeddings=embedding.tolist(),
            route_classes=routes,
            log_det=log_det,
            new_z={agent: z.tolist() for agent, z in zip(mutated, new_z)},
            restored={s: [e.iteration, e.slot] for s, e in restored.items()},
            elite_returns=[e.ret for e in elites],
            recall=not mutate,
            protected=protected,
        )
        self.events.append(event)
        return event

    def _protected(self, chosen: list[int], reached_goal: torch.Tensor | None) -> list[int]:
        """The agents at the goal that the rule did not choose, which ``keep_successful`` keeps too."""
        if not self.keep_successful or reached_goal is None:
            return []
        at_goal = torch.as_tensor(reached_goal, dtype=torch.bool).flatten()
        if at_goal.numel() != self.num_agents:
            raise ValueError(
                f"reached_goal: needs one flag per agent ({self.num_agents}), got shape {tuple(at_goal.shape)}"
            )
        chosen_set = set(chosen)
        return [i for i in at_goal.nonzero().flatten().tolist() if i not in chosen_set]

    def _select_on(self, iteration: int, evaluation: Any, *, mutate: bool) -> SelectionEvent:
        """:meth:`select_and_mutate` on an evaluation the caller made: its rollout, route classes and, where it
        has them, which agents reached the goal."""
        return self.select_and_mutate(
            iteration,
            evaluation.rollout,
            evaluation.route_classes,
            mutate=mutate,
            reached_goal=getattr(evaluation, "reached_goal", None),
        )

    def recall(self, iteration: int, evaluation: Any) -> SelectionEvent:
        """The last selection of an elitist run: the agents the previous selection kept compete with the
        current ones once more, and those the DPP picks come back in place of current agents it did not pick
        (their own slots where free, :func:`restoration_slots`); nothing is mutated.

        After it the population holds the K best-and-different agents of the current N and the earlier K,
        and the N - K others as training left them: what a run keeps, with a route that training lost
        after the last selection brought back.

        Args:
            iteration: the training iteration, recorded in the event.
            evaluation: an evaluation of the current agents, as for :meth:`select`.

        Raises:
            ValueError: if the controller is not elitist (there is nothing to recall).
        """
        if not self.elitist:
            raise ValueError(
                "recall: needs elitist=True (the agents of the previous selection are what it recalls)"
            )
        return self._select_on(iteration, evaluation, mutate=False)

    def _anchor_selected(
        self,
        iteration: int,
        rollout: TensorDictBase,
        kept: list[int],
        restored: dict[int, KeptAgent],
        mutated: list[int],
    ) -> None:
        """The hold after a selection: kept agents on the episodes they were selected on (``hold_kept``; else
        they keep what they had), returning ones on their own anchors, mutated ones released."""
        episodes = rollout[:, 0] if rollout.batch_dims == 3 else rollout
        for agent in range(self.num_agents):
            if agent in restored:
                self.hold.set_anchor(agent, restored[agent].anchor, iteration=iteration)
            elif agent in kept and self.hold_kept:
                self.hold.anchor(agent, episodes[agent], iteration=iteration)
            elif agent in mutated:
                self.hold.release(agent)

    def observe(self, iteration: int, evaluation: Any) -> None:
        """After an evaluation (an :class:`~torchrl_htse.experiment.Evaluation`): with a hold and
        ``hold_success``, anchor every agent at the task's goal to that episode, labelled with its route class
        (with ``hold_first_episode``, one still at the goal by the route class it is anchored to only has its
        weight renewed). The evaluation a selection of this iteration was made on is skipped (the selection
        anchored what it kept; the others changed)."""
        if self.hold is None or not self.hold_success or evaluation.reached_goal is None:
            return
        if self.events and self.events[-1].iteration == iteration:
            return
        episodes = evaluation.rollout[:, 0]
        routes = getattr(evaluation, "route_classes", None)
        for agent in evaluation.reached_goal.nonzero().flatten().tolist():
            route = 0 if routes is None else int(routes[agent])  # a task without route classes: one class
            if self.hold_first_episode and self.hold.label_of(agent) == route:
                self.hold.renew(agent, iteration=iteration)
            else:
                self.hold.anchor(agent, episodes[agent], iteration=iteration, label=route)

    def set_iteration(self, iteration: int) -> None:
        """The training iteration about to be trained (the hold fades with it); call it before each update."""
        if self.hold is not None:
            self.hold.set_iteration(iteration)

    def restore(self, slot: int, agent: KeptAgent) -> None:
        """Put an earlier kept agent into ``slot``: its actor, critic and code, with fresh optimiser state."""
        self.z[slot] = agent.z
        self.collector.set_agent(slot, agent.actor)
        self.ppo.reset_agent(slot, critic=agent.critic)

    def _kept_agent(
        self, slot: int, ret: float, embedding: torch.Tensor, iteration: int, origin: int
    ) -> KeptAgent:
        return KeptAgent(
            actor=self.collector.get_agent(slot),
            critic=self.ppo.critic_population.get_agent(slot),
            z=self.z[slot].clone(),
            ret=ret,
            embedding=embedding.detach().clone(),
            iteration=iteration,
            slot=origin,
            anchor=None if self.hold is None else self.hold.anchor_of(slot),
        )

    def select(self, iteration: int, evaluation: Any) -> SelectionEvent:
        """:meth:`select_and_mutate` on an evaluation of the current agents (anything with ``rollout`` and
        ``route_classes``, such as :class:`~torchrl_htse.experiment.Evaluation`; its ``reached_goal``, where it
        has one, for ``keep_successful``)."""
        return self._select_on(iteration, evaluation, mutate=True)

    def step(self, iteration: int) -> SelectionEvent | None:
        """Select and mutate when ``iteration`` (1-based count of finished iterations) is a multiple of ``interval``
        (:func:`selection_due`; the recipes add the end of the run through :meth:`HTSEConfig.selects_after`)."""
        if selection_due(iteration, self.interval):
            return self.select_and_mutate(iteration)
        return None

    def state_dict(self) -> dict[str, Any]:
        """Codes, generator state and selection history, for checkpoints."""
        return {
            "z": self.z.clone(),
            "generator": self.generator.get_state(),
            "selection_generator": self.selection_generator.get_state(),
            "events": [e.to_dict() for e in self.events],
            "kept": [dict(vars(k)) for k in self.kept],
            **({} if self.hold is None else {"hold": self.hold.state_dict()}),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` saved (the agents' weights are restored with the collector's policy)."""
        self.z.copy_(state["z"])
        self.generator.set_state(state["generator"])
        if "selection_generator" in state:  # checkpoints from before the selection rules had none
            self.selection_generator.set_state(state["selection_generator"])
        self.events = [SelectionEvent.from_dict(e) for e in state["events"]]
        self.kept = [KeptAgent(**k) for k in state.get("kept", [])]
        if self.hold is not None and "hold" in state:
            self.hold.load_state_dict(state["hold"])
