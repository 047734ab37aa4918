"""DvD's diversity term: ``-lambda log det(K)`` over the agents' behavioural embeddings.

Diversity via Determinants (Parker-Holder et al., 2020, "Effective Diversity in Population Based
Reinforcement Learning") trains a population jointly on the sum of the agents' objectives plus
``lambda`` times the log-determinant of a kernel matrix over *behavioural embeddings*: agent
``i``'s embedding is the concatenation of its deterministic actions on a batch of states shared by
the whole population. The determinant is the squared volume the embeddings span in the kernel's
feature space, so it grows when every agent moves away from *all* the others at once, rather than
from its nearest neighbour, and vanishes when two agents act alike.

* :func:`dvd_kernel`: the RBF kernel matrix over embeddings;
* :func:`dvd_log_det`: its log-determinant, the population diversity ``log Div``;
* :class:`DvDLoss`: the TorchRL ``LossModule`` returning ``-lambda log det(K)`` for a population actor,
  on states it samples from the batch it is given (pass it to
  :class:`~torchrl_htse.population.PopulationPPO` as ``extra_loss`` to train DvD-PPO).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_htse._keys import ACTION
from torchrl_htse._validation import check_non_negative, check_positive, check_positive_int
from torchrl_htse.modules import find_population_module

__all__ = ["DvDLoss", "dvd_kernel", "dvd_log_det"]


def _check_embeddings(embeddings: object) -> torch.Tensor:
    if not isinstance(embeddings, torch.Tensor) or embeddings.ndim != 2 or embeddings.shape[0] < 1:
        shape = tuple(embeddings.shape) if isinstance(embeddings, torch.Tensor) else type(embeddings).__name__
        raise ValueError(f"embeddings must have shape [N, D] with N >= 1 agents, got {shape}")
    if not torch.isfinite(embeddings).all():
        raise ValueError("embeddings must be finite (no NaN or inf)")
    return embeddings


def dvd_kernel(embeddings: torch.Tensor, *, length_scale: float | None = None) -> torch.Tensor:
    """DvD's kernel matrix ``K_ij = exp(-||x_i - x_j||^2 / (2 l^2))`` over behavioural embeddings.

    The squared-exponential (RBF) kernel of DvD. **Bandwidth**: DvD's reference implementation
    calls ``sklearn.metrics.pairwise.rbf_kernel`` with its default ``gamma = 1 / D``, i.e.
    ``2 l^2 = D`` with ``D`` the embedding size (number of shared states times action size); this is
    the default here (``length_scale=None``). Then ``K_ij = exp(-mean_d (x_id - x_jd)^2)``: the
    kernel depends on the mean squared action difference per state and action coordinate, so its
    scale does not change with the number of shared states. (DvD-ES also standardises the
    embeddings across the population before its gradient-free determinant; that is not done here:
    with gradients, dividing by the population's spread would blow up for near-identical agents.)

    Squared distances are computed from the differences directly (not ``cdist``), so the kernel is
    exact and differentiable at distance 0.

    Args:
        embeddings: ``[N, D]``, one behavioural embedding per agent.

    Keyword Args:
        length_scale: ``l`` > 0; ``None`` takes ``sqrt(D / 2)`` (DvD's ``gamma = 1 / D``).

    Returns:
        ``[N, N]``, symmetric, ones on the diagonal.

    Raises:
        ValueError: if ``embeddings`` is not a finite ``[N, D]`` tensor or ``length_scale <= 0``.

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.dvd import dvd_kernel
        >>> x = torch.tensor([[0.0, 0.0], [1.0, 1.0]])  # D = 2: 2 l^2 = 2
        >>> dvd_kernel(x)  # exp(-2 / 2) off the diagonal
        tensor([[1.0000, 0.3679],
                [0.3679, 1.0000]])
    """
    _check_embeddings(embeddings)
    if length_scale is None:
        two_l2 = float(embeddings.shape[1])
    else:
        two_l2 = 2.0 * check_positive("length_scale", length_scale) ** 2
    squared = (embeddings.unsqueeze(1) - embeddings.unsqueeze(0)).pow(2).sum(-1)
    return torch.exp(-squared / two_l2)


def dvd_log_det(
    embeddings: torch.Tensor, *, length_scale: float | None = None, jitter: float = 1e-6
) -> torch.Tensor:
    """The population diversity of DvD in log form, ``log det(K + jitter I)``, ``K`` from :func:`dvd_kernel`.

    DvD defines the diversity of a population as ``Div = det(K)``; its gradient-based variant
    maximises ``log det(K)``. It is 0 for agents whose embeddings are far apart from one another
    (``K -> I``) and tends to ``-inf`` as two agents' embeddings meet (two equal rows of ``K``). The
    small ``jitter`` on the diagonal keeps it finite and its gradient bounded then. It is computed
    in float64 (a Cholesky factorisation) and returned in the embeddings' dtype.

    Args:
        embeddings: ``[N, D]``.

    Keyword Args:
        length_scale: the kernel's ``l`` (see :func:`dvd_kernel`).
        jitter: added to the diagonal, >= 0.

    Returns:
        A scalar.

    Raises:
        ValueError: for bad embeddings, ``length_scale`` or ``jitter``, or if ``K + jitter I`` is not
            positive definite (only possible with ``jitter=0`` and two equal embeddings).

    Examples:
        >>> import torch
        >>> from torchrl_htse.baselines.dvd import dvd_log_det
        >>> x = torch.tensor([[0.0, 0.0], [1.0, 1.0]])
        >>> dvd_log_det(x, jitter=0.0)  # log(1 - exp(-2))
        tensor(-0.1454)
        >>> dvd_log_det(torch.zeros(2, 2)) < -13  # identical agents: log(2e-6)
        tensor(True)
    """
    jitter = check_non_negative("jitter", jitter)
    kernel = dvd_kernel(embeddings.to(torch.float64), length_scale=length_scale)
    if jitter > 0:
        kernel = kernel + jitter * torch.eye(kernel.shape[0], dtype=kernel.dtype, device=kernel.device)
    factor, info = torch.linalg.cholesky_ex(kernel)
    if info.item() != 0:
        raise ValueError(
            "embeddings give a singular kernel matrix (two agents with equal embeddings); use jitter > 0"
        )
    return (2.0 * torch.diagonal(factor).log().sum()).to(embeddings.dtype)


class DvDLoss(LossModule):
    """DvD's diversity loss ``-lambda log det(K)`` for a population actor, on states it samples.

    DvD maximises ``sum_i J(pi_i) + lambda log Div(Theta)``; as a loss to *minimise* next to the
    agents' PPO losses, this module returns ``loss_diversity = -lambda log det(K)`` (already
    weighted, TorchRL's convention for ``loss_*`` entries). ``K`` is :func:`dvd_kernel` over the
    agents' behavioural embeddings: agent ``i``'s embedding is its **deterministic action** (the
    distribution's ``deterministic_sample``; for the TanhNormal of
    :func:`~torchrl_htse.modules.make_population_actor`, the squashed ``loc``) on each of
    ``num_states`` states, concatenated. The states are drawn without replacement from the
    tensordict passed in, whatever its batch shape (all its entries are pooled, so a PPO minibatch
    ``[N, B]`` gives states from every agent's recent experience), and every agent is evaluated on
    the same ones. DvD uses 20 states; the HTSE paper sets ``lambda = 0.01`` (searched over
    ``{0.001, 0.01, 0.1, 0.5}``). For DvD's adaptive ``lambda``, set :attr:`coef` from a
    :class:`~torchrl_htse.baselines.dvd.DvDBandit` every iteration.

    The term couples the agents: agent ``i``'s gradient depends on every other agent's actions on the
    shared states. It reaches the actor's stacked parameters only (nothing else is trained). Two
    agents that act *exactly* alike get no gradient from it (the RBF kernel is flat at distance 0),
    but any difference between them is pushed apart, the harder the closer they are. Inside
    :class:`~torchrl_htse.population.PopulationPPO` the states are drawn afresh from every minibatch.

    Also returned, detached, for logging: ``log_det`` and ``kernel_mean`` (the mean off-diagonal
    entry of ``K``: 1 when all agents act alike, 0 when all are far apart).

    Args:
        actor: the population actor, a :class:`~torchrl.modules.ProbabilisticActor` around a
            :class:`~torchrl_htse.modules.PopulationModule` (as
            :func:`~torchrl_htse.modules.make_population_actor` builds it), or a
            :class:`~torchrl_htse.modules.PopulationModule` of deterministic policies writing the
            ``action`` key (see :meth:`set_keys`).

    Keyword Args:
        coef: ``lambda`` >= 0 (0 turns the term off; the gradient is then zero).
        num_states: number of shared states ``M`` per evaluation (DvD: 20).
        length_scale: the kernel's ``l``; ``None`` gives ``2 l^2 = M * action_dim`` (see :func:`dvd_kernel`).
        jitter: added to the kernel's diagonal before the log-determinant.
        generator: random generator for drawing the states (default: torch's global one).

    Raises:
        ValueError: if ``actor`` holds no (or several) population modules, or an argument is out of range.

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import NormalParamExtractor, TensorDictModule
        >>> from torchrl.data import Bounded
        >>> from torchrl_htse.modules import make_population_actor
        >>> from torchrl_htse.baselines.dvd import DvDLoss
        >>> _ = torch.manual_seed(0)
        >>> nets = [TensorDictModule(nn.Sequential(nn.Linear(6, 4), NormalParamExtractor()),
        ...                          ["observation"], ["loc", "scale"]) for _ in range(3)]
        >>> actor = make_population_actor(nets, Bounded(-1.0, 1.0, (2,)))
        >>> loss = DvDLoss(actor, coef=0.01, num_states=20)
        >>> batch = TensorDict(observation=torch.randn(3, 64, 6), batch_size=[3, 64])  # [N, B]
        >>> out = loss(batch)
        >>> out["loss_diversity"].shape, bool(out["log_det"] < 0), bool(0 < out["kernel_mean"] < 1)
        (torch.Size([]), True, True)
        >>> out["loss_diversity"].backward()  # reaches every agent's actor parameters
        >>> actor.module[0].params["module", "0", "weight"].grad.shape
        torch.Size([3, 4, 6])
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss.

        Attributes:
            action: where a deterministic :class:`~torchrl_htse.modules.PopulationModule` actor
                writes its action (unused with a probabilistic actor, whose distribution is read).
        """

        action: NestedKey = ACTION

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_diversity", "log_det", "kernel_mean"]

    def __init__(
        self,
        actor: TensorDictModuleBase,
        *,
        coef: float = 0.01,
        num_states: int = 20,
        length_scale: float | None = None,
        jitter: float = 1e-6,
        generator: torch.Generator | None = None,
    ) -> None:
        population = find_population_module(actor, name="actor")
        super().__init__()
        self.actor = actor
        self.coef = coef
        self.num_states = check_positive_int("num_states", num_states)
        self.length_scale = None if length_scale is None else check_positive("length_scale", length_scale)
        self.jitter = check_non_negative("jitter", jitter)
        self.generator = generator
        self.__dict__["_population"] = population  # not registered twice

    @property
    def coef(self) -> float:
        """``lambda``, the weight of the log-determinant (settable, e.g. by a bandit)."""
        return self._coef

    @coef.setter
    def coef(self, value: float) -> None:
        self._coef = check_non_negative("coef", value)

    @property
    def num_agents(self) -> int:
        """The population size N."""
        return self._population.num_agents

    @property
    def in_keys(self) -> list[NestedKey]:
        """What the actor reads from a state (the entries this loss samples)."""
        return list(self._population.in_keys)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no value estimator

    def sample_states(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Draws the ``num_states`` shared states from ``tensordict`` (any batch shape), without replacement.

        Returns:
            A tensordict of batch size ``[num_states]`` holding the actor's input entries.

        Raises:
            ValueError: if ``tensordict`` lacks the actor's inputs or holds fewer than ``num_states`` states.
        """
        if not isinstance(tensordict, TensorDictBase):
            raise ValueError(f"tensordict: expected a TensorDict of states, got {type(tensordict).__name__}")
        missing = [k for k in self.in_keys if k not in tensordict.keys(include_nested=True)]
        if missing:
            raise ValueError(f"tensordict: missing the actor's inputs {missing}")
        states = tensordict.select(*self.in_keys)
        if states._has_names():
            states.names = None
        states = states.reshape(-1)
        if states.batch_size[0] < self.num_states:
            raise ValueError(
                f"tensordict: holds {states.batch_size[0]} states, fewer than num_states={self.num_states}"
            )
        index = torch.randperm(states.batch_size[0], generator=self.generator)[: self.num_states]
        return states[index.to(states.device)]

    def embeddings(self, states: TensorDictBase) -> torch.Tensor:
        """The agents' behavioural embeddings on ``states`` ``[M]``: deterministic actions, ``[N, M * A]``."""
        n = self.num_agents
        td = states.unsqueeze(0).expand(n, *states.batch_size).clone(False)  # [N, M], shared states
        if hasattr(self.actor, "get_dist"):
            action = self.actor.get_dist(td).deterministic_sample
        else:
            action = self.actor(td).get(self.tensor_keys.action)
        return action.reshape(n, -1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Samples ``num_states`` shared states from ``tensordict`` and returns ``-coef * log det(K)``."""
        embeddings = self.embeddings(self.sample_states(tensordict))
        log_det = dvd_log_det(embeddings, length_scale=self.length_scale, jitter=self.jitter)
        with torch.no_grad():
            kernel = dvd_kernel(embeddings.detach(), length_scale=self.length_scale)
            n = kernel.shape[0]
            off_diagonal = (kernel.sum() - kernel.diagonal().sum()) / max(n * (n - 1), 1)
        return TensorDict(
            {
                "loss_diversity": -self.coef * log_det,
                "log_det": log_det.detach(),
                "kernel_mean": off_diagonal,
            },
            batch_size=[],
        )
