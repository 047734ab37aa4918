"""TorchRL faces of the DPP selection: a TensorDict module that marks, a transform that subsamples."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.transforms import Transform

from torchrl_htse._keys import DPP_ORDER, DPP_SELECTED, EMBEDDING, QUALITY
from torchrl_htse.dpp._checks import check_eps, check_int, check_theta
from torchrl_htse.dpp._kernel import _QUALITY_SCALES, QualityScale
from torchrl_htse.dpp._select import SelectResult, select

__all__ = ["DPPSelect", "DPPSubsample"]


def _key_pair(owner: str, name: str, keys: Sequence[NestedKey], meaning: str) -> list[NestedKey]:
    keys = list(keys)
    if len(keys) != 2:
        raise ValueError(f"{owner}: {name} must hold 2 keys ({meaning}), got {keys!r}")
    return keys


def _check_options(owner: str, k: int, theta: float, quality_scale: str, eps: float | None) -> None:
    check_int(owner, "k", k, 1)
    check_theta(owner, theta)
    if quality_scale not in _QUALITY_SCALES:
        raise ValueError(f"{owner}: quality_scale must be one of {_QUALITY_SCALES}, got {quality_scale!r}")
    if eps is not None:
        check_eps(owner, eps)


class _FillWarning:
    """Remembers each call's ``num_greedy`` and warns once when the greedy ran out of rank before ``k``."""

    #: ``[...]`` how many of the ``k`` of each set the last call chose for diversity; the rest were filled
    #: by quality alone (the embeddings span fewer than ``k`` directions). None before the first call.
    num_greedy: torch.Tensor | None = None
    _warned: bool = False

    def _note_fill(self, result: SelectResult) -> None:
        self.num_greedy = result.num_greedy
        least = int(result.num_greedy.min())
        if least < self.k and not self._warned:
            self._warned = True
            warnings.warn(
                f"{type(self).__name__}: the embeddings span fewer directions than k = {self.k}: only {least} "
                f"of the {self.k} were chosen for diversity, the other {self.k - least} by quality alone "
                "(see num_greedy); use richer embeddings or a smaller k. Warned once per module.",
                stacklevel=3,
            )


def _select_candidates(
    owner: str,
    tensordict: TensorDictBase,
    keys: Sequence[NestedKey],
    k: int,
    theta: float,
    quality_scale: QualityScale,
    eps: float | None,
) -> SelectResult:
    """Reads embedding and quality over the tensordict's last batch dim (the candidates) and selects."""
    if tensordict.batch_dims < 1:
        raise ValueError(
            f"{owner}: the tensordict needs at least one batch dim (its last one holds the candidates), "
            f"got batch_size {tuple(tensordict.batch_size)}"
        )
    embedding_key, quality_key = keys
    batch = tensordict.batch_size
    if batch[-1] == 0:
        raise ValueError(
            f"{owner}: the tensordict holds no candidates (its last batch dim is 0, batch_size "
            f"{tuple(batch)}): k must be in [1, N] for N candidates, got k = {k}"
        )
    embedding = tensordict.get(embedding_key, None)
    quality = tensordict.get(quality_key, None)
    for key, value in ((embedding_key, embedding), (quality_key, quality)):
        if value is None:
            raise KeyError(
                f"{owner}: key {key!r} not found in the tensordict (keys: {list(tensordict.keys())})"
            )
    if embedding.ndim == len(batch):
        raise ValueError(
            f"{owner}: {embedding_key!r} must hold one vector per candidate, shape {(*batch, 'd')}, "
            f"got {tuple(embedding.shape)}"
        )
    embedding = embedding.reshape(*batch, -1)  # trailing dims (e.g. an image) become one vector
    if quality.shape == (*batch, 1):
        quality = quality.squeeze(-1)
    if quality.shape != batch:
        raise ValueError(
            f"{owner}: {quality_key!r} must hold one scalar per candidate, shape {tuple(batch)} or "
            f"{(*batch, 1)}, got {tuple(quality.shape)}"
        )
    return select(quality, embedding, k, theta, quality_scale=quality_scale, eps=eps)


class DPPSelect(_FillWarning, TensorDictModuleBase):
    """Marks ``k`` diverse, high-quality candidates of a tensordict: HTSE's selection (paper Eq. 6-9).

    The candidates are the entries along the tensordict's **last batch dim**: a population
    ``[N]``, a batch of candidate sets ``[B, N]``, ... Each candidate has an embedding (any shape
    after the batch dims, flattened into one vector) and a scalar quality (``[..., N]`` or
    ``[..., N, 1]``). :func:`select` chooses exactly ``k`` of each set; the module writes a
    boolean mask and the pick order, both of shape ``[..., N]``, so they stay with their
    candidate under indexing, masking and stacking.

    It is a plain :class:`~tensordict.nn.TensorDictModuleBase`: it composes in a
    :class:`~tensordict.nn.TensorDictSequential` behind whatever computes the embedding and the
    quality, and needs nothing else of this library.

    Args:
        k: how many candidates to keep per set, in ``[1, N]`` (checked against ``N`` at call time).
        theta: the quality-diversity trade-off, in ``[0, 1)``: ``0`` is diversity alone, values
            near ``1`` approach the top-``k`` by quality. Defaults to the paper's ``0.5``.

    Keyword Args:
        in_keys: ``(embedding, quality)`` keys. Defaults to ``("embedding", "quality")``.
        out_keys: ``(selected, order)`` keys. ``selected`` is a bool mask of the kept candidates;
            ``order`` is each candidate's position in the pick order (``0`` for the first pick),
            ``-1`` where not kept. Defaults to ``("dpp_selected", "dpp_order")``.
        quality_scale: how qualities become the kernel's scaled returns, see :func:`scale_quality`.
        eps: diversity-gain threshold of :func:`select`; ``None`` for its dtype-aware default.

    When the embeddings span fewer than ``k`` directions, :func:`select` fills the last slots by quality;
    :attr:`num_greedy` then says how many of each set were chosen for diversity, and the module warns once.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_htse.dpp import DPPSelect
        >>> population = TensorDict(
        ...     embedding=torch.tensor([[1.0, 0.0], [1.0, 0.01], [0.0, 1.0], [0.6, -0.8]]),
        ...     quality=torch.tensor([5.0, 4.9, 1.0, 3.0]),
        ...     batch_size=[4],
        ... )
        >>> out = DPPSelect(k=2)(population)
        >>> out["dpp_selected"]  # 1 nearly copies 0; 3 differs and beats 2
        tensor([ True, False, False,  True])
        >>> out["dpp_order"]
        tensor([ 0, -1, -1,  1])
        >>> keep = population[population["dpp_selected"]]  # the survivors
        >>> keep.batch_size
        torch.Size([2])
        >>> batched = DPPSelect(k=2)(population.expand(3, 4).clone())  # sets of candidates
        >>> batched["dpp_selected"].shape
        torch.Size([3, 4])
        >>> select_all = DPPSelect(k=3, theta=0.0)
        >>> import warnings
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always")
        ...     _ = select_all(population.clone())  # 2-d embeddings: the third pick is a quality fill
        >>> select_all.num_greedy, len(caught)
        (tensor(2), 1)
    """

    def __init__(
        self,
        k: int,
        theta: float = 0.5,
        *,
        in_keys: Sequence[NestedKey] = (EMBEDDING, QUALITY),
        out_keys: Sequence[NestedKey] = (DPP_SELECTED, DPP_ORDER),
        quality_scale: QualityScale = "standardize",
        eps: float | None = None,
    ) -> None:
        super().__init__()
        owner = type(self).__name__
        _check_options(owner, k, theta, quality_scale, eps)
        self.in_keys = _key_pair(owner, "in_keys", in_keys, "embedding, quality")
        self.out_keys = _key_pair(owner, "out_keys", out_keys, "selected mask, pick order")
        self.k = int(k)
        self.theta = float(theta)
        self.quality_scale = quality_scale
        self.eps = eps

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Writes the selection mask and pick order into ``tensordict`` and returns it."""
        result = _select_candidates(
            type(self).__name__, tensordict, self.in_keys, self.k, self.theta, self.quality_scale, self.eps
        )
        self._note_fill(result)
        index = result.index
        order = torch.full(tensordict.batch_size, -1, dtype=torch.long, device=index.device)
        order.scatter_(-1, index, torch.arange(self.k, device=index.device).expand_as(index))
        selected_key, order_key = self.out_keys
        tensordict.set(selected_key, order >= 0)
        tensordict.set(order_key, order)
        return tensordict

    def extra_repr(self) -> str:
        return f"k={self.k}, theta={self.theta}, in_keys={self.in_keys}, out_keys={self.out_keys}"


class DPPSubsample(_FillWarning, Transform):
    """Keeps ``k`` diverse, high-quality entries of each tensordict it sees, e.g. of a replay-buffer sample.

    A TorchRL :class:`~torchrl.envs.transforms.Transform` for :meth:`ReplayBuffer.append_transform
    <torchrl.data.ReplayBuffer.append_transform>`: every sampled batch of ``N`` entries comes out
    as the ``k`` chosen by :func:`select` (in pick order), so a learner trains on a batch that
    covers the buffer's variety instead of its most common cases. Appended with
    ``rb.append_transform(DPPSubsample(k), invert=True)`` (an option of the buffer's method, not of
    this class) it runs on writing instead, and the buffer only stores a diverse subset of each
    incoming batch. Like :class:`DPPSelect` it records :attr:`num_greedy` and warns once when the
    embeddings span fewer than ``k`` directions and the last slots are filled by quality.
    Exact duplicates (sampling with replacement) have no diversity gain, so they are only kept
    when fewer than ``k`` distinct entries exist.

    The candidates are the entries along the tensordict's last batch dim (``[N]``, or ``[B, N]``
    giving ``[B, k]``). The embedding entry can have any shape after the batch dims (flattened
    into one vector; cosine similarity is used, so centre features that are all positive). The
    quality entry is ``[..., N]`` or ``[..., N, 1]`` (e.g. ``("next", "reward")``).

    It changes the batch size, so it cannot sit in a :class:`~torchrl.envs.TransformedEnv`; and a
    :class:`~torchrl.data.TensorDictReplayBuffer` cannot write its sample metadata (``"index"``)
    into a shrunk batch: use a plain :class:`~torchrl.data.ReplayBuffer` over a tensordict
    storage, or :class:`DPPSelect` to keep the batch and mark the chosen entries.

    Args:
        k: how many entries to keep per set, in ``[1, N]`` (checked against ``N`` at call time).
        theta: the quality-diversity trade-off, in ``[0, 1)``. Defaults to ``0.5``.

    Keyword Args:
        in_keys: ``(embedding, quality)`` keys. Defaults to ``("embedding", "quality")``.
        quality_scale: how qualities become the kernel's scaled returns, see :func:`scale_quality`.
        eps: diversity-gain threshold of :func:`select`; ``None`` for its dtype-aware default.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, ReplayBuffer
        >>> from torchrl_htse.dpp import DPPSubsample
        >>> _ = torch.manual_seed(0)
        >>> rb = ReplayBuffer(storage=LazyTensorStorage(100), batch_size=64)
        >>> _ = rb.extend(TensorDict(
        ...     observation=torch.randn(100, 32), reward=torch.randn(100, 1), batch_size=[100]
        ... ))
        >>> _ = rb.append_transform(DPPSubsample(k=16, in_keys=("observation", "reward")))
        >>> rb.sample().batch_size
        torch.Size([16])
    """

    def __init__(
        self,
        k: int,
        theta: float = 0.5,
        *,
        in_keys: Sequence[NestedKey] = (EMBEDDING, QUALITY),
        quality_scale: QualityScale = "standardize",
        eps: float | None = None,
    ) -> None:
        owner = type(self).__name__
        _check_options(owner, k, theta, quality_scale, eps)
        super().__init__(in_keys=_key_pair(owner, "in_keys", in_keys, "embedding, quality"), out_keys=[])
        self.k = int(k)
        self.theta = float(theta)
        self.quality_scale = quality_scale
        self.eps = eps

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Returns the ``k`` chosen entries of ``tensordict``, ``[..., N] -> [..., k]``, in pick order."""
        return self._call(tensordict)

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        # Reached by forward (replay-buffer sampling) and by the inverse pass of invert=True (writing).
        result = _select_candidates(
            type(self).__name__, tensordict, self.in_keys, self.k, self.theta, self.quality_scale, self.eps
        )
        self._note_fill(result)
        if tensordict.batch_dims == 1:
            return tensordict[result.index]
        return tensordict.gather(dim=-1, index=result.index)

    def _env_error(self) -> RuntimeError:
        return RuntimeError(
            f"{type(self).__name__} changes the batch size: use it on replay-buffer samples or plain "
            "tensordicts, not inside an environment"
        )

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        raise self._env_error()

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        raise self._env_error()

    def __repr__(self) -> str:
        return f"{type(self).__name__}(k={self.k}, theta={self.theta}, in_keys={self.in_keys})"
