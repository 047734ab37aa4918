"""A TorchRL replay sampler whose batches are diverse and good: one greedy MAP on a uniform candidate pool."""

from __future__ import annotations

import logging
import math
from typing import Any, Literal, get_args

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl._utils import logger as _torchrl_logger
from torchrl.data.replay_buffers.samplers import PrioritizedSampler
from torchrl.data.replay_buffers.storages import Storage

from torchrl_htse.dpp._checks import SELECT_EPS, check_int, check_theta
from torchrl_htse.dpp._greedy import greedy_map
from torchrl_htse.dpp._kernel import (
    _QUALITY_SCALES,
    QualityScale,
    normalize_embedding,
    scale_quality,
    theta_to_beta,
)

__all__ = ["DPPSampler", "TensorPrioritizedSampler"]

#: How two candidates' embeddings are compared: a Gaussian (RBF) kernel on their distance, or their cosine.
Similarity = Literal["rbf", "cosine"]
_SIMILARITIES = get_args(Similarity)

#: Similarities under this count as 0 in the pool's kernel (see ``DPPSampler._pool_kernel``).
_SIMILARITY_FLOOR = 1e-6

#: Rows of the pool's distance matrix whose entries give the median lengthscale (the pool is uniform:
#: a block of rows is as good a sample of the pairs as all of them, at a fraction of the cost).
_MEDIAN_ROWS = 64


def _is_key(value: object) -> bool:
    if isinstance(value, str):
        return bool(value)
    return isinstance(value, tuple) and bool(value) and all(isinstance(v, str) and v for v in value)


def _check_options(
    owner: str,
    *,
    embedding_key: object,
    quality_key: object,
    theta: object,
    pool_factor: object,
    similarity: object,
    lengthscale: object,
    quality_scale: object,
) -> dict[str, Any]:
    """The DPP options of :class:`DPPSampler`, checked; a ``ValueError`` names the first one out of range."""
    if not _is_key(embedding_key):
        raise ValueError(f"{owner}: embedding_key must be a str or a tuple of str, got {embedding_key!r}")
    if quality_key is not None and not _is_key(quality_key):
        raise ValueError(
            f"{owner}: quality_key must be None (the stored priorities), a str or a tuple of str, got {quality_key!r}"
        )
    theta = check_theta(owner, theta)
    pool_factor = check_int(owner, "pool_factor", pool_factor, 1)
    if similarity not in _SIMILARITIES:
        raise ValueError(f"{owner}: similarity must be one of {_SIMILARITIES}, got {similarity!r}")
    if lengthscale is not None:
        if (
            isinstance(lengthscale, bool)
            or not isinstance(lengthscale, (int, float))
            or not math.isfinite(lengthscale)
            or lengthscale <= 0
        ):
            raise ValueError(
                f"{owner}: lengthscale must be None (the median heuristic) or a finite float > 0, got {lengthscale!r}"
            )
        if similarity != "rbf":
            raise ValueError(
                f"{owner}: lengthscale is an option of similarity='rbf', got similarity={similarity!r}"
            )
        lengthscale = float(lengthscale)
    if quality_scale not in _QUALITY_SCALES:
        raise ValueError(f"{owner}: quality_scale must be one of {_QUALITY_SCALES}, got {quality_scale!r}")
    return {
        "embedding_key": embedding_key,
        "quality_key": quality_key,
        "theta": theta,
        "pool_factor": pool_factor,
        "similarity": similarity,
        "lengthscale": lengthscale,
        "quality_scale": quality_scale,
    }


class _TensorTree:
    """The part of TorchRL's C++ sum and min segment trees that :class:`PrioritizedSampler` uses, on a tensor.

    A sum or min over a range and the prefix-sum search are ``O(capacity)`` torch calls instead of the trees'
    ``O(log capacity)``; reading and writing entries are plain indexing.
    """

    def __init__(self, capacity: int, op: Literal["sum", "min"], dtype: torch.dtype) -> None:
        self.op = op
        neutral = 0.0 if op == "sum" else float("inf")  # what an entry never written holds
        self.values = torch.full((capacity,), neutral, dtype=dtype)
        self.device = self.values.device

    def __getitem__(self, index: Any) -> torch.Tensor:
        return self.values[torch.as_tensor(index, dtype=torch.long)]

    def __setitem__(self, index: Any, value: Any) -> None:
        self.values[torch.as_tensor(index, dtype=torch.long)] = torch.as_tensor(
            value, dtype=self.values.dtype
        )

    def query(self, start: int, end: int) -> float:
        """The sum (or min) of the entries ``[start, end)``."""
        part = self.values[int(start) : int(end)]
        return float(part.sum() if self.op == "sum" else part.min())

    def scan_lower_bound(self, mass: Any) -> torch.Tensor:
        """The smallest ``i`` with ``sum(values[: i + 1]) >= mass``, per mass (the C++ tree's rule)."""
        mass = torch.as_tensor(mass, dtype=self.values.dtype)
        return torch.searchsorted(self.values.cumsum(0), mass)


class TensorPrioritizedSampler(PrioritizedSampler):
    """TorchRL's :class:`~torchrl.data.PrioritizedSampler` with its priority trees held in plain tensors.

    The same proportional prioritized replay (Schaul et al., 2015), arguments, importance weights and
    ``state_dict``, for installs where TorchRL's C++ extension does not load (the wheel of TorchRL 0.15 is
    built against another torch than 2.13, and ``PrioritizedSampler`` then fails at construction with
    "SumSegmentTreeFp32 is not available"). Sampling costs ``O(capacity)`` torch calls (a cumulative sum and
    a search) instead of ``O(batch log capacity)``: well under a millisecond at a capacity of ``1e5``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from torchrl_htse.dpp import TensorPrioritizedSampler
        >>> rb = TensorDictReplayBuffer(
        ...     storage=LazyTensorStorage(4), sampler=TensorPrioritizedSampler(4, alpha=1.0, beta=0.5)
        ... )
        >>> _ = rb.extend(TensorDict(x=torch.arange(4), batch_size=[4]))
        >>> rb.update_priority(torch.arange(4), torch.tensor([0.0, 0.0, 0.0, 1.0]))
        >>> rb.sample(5)["x"]  # only entry 3 has a priority above eps
        tensor([3, 3, 3, 3, 3])
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        # PrioritizedSampler logs TorchRL's "C++ binaries" warning at every construction where they are
        # missing; this class does not need them
        level = _torchrl_logger.level
        _torchrl_logger.setLevel(logging.ERROR)
        try:
            super().__init__(*args, **kwargs)
        finally:
            _torchrl_logger.setLevel(level)

    def _init(self) -> None:
        if self._device is not None and self._device.type != "cpu":
            raise ValueError(f"{type(self).__name__}: the trees are CPU tensors, got device={self._device}")
        if self.dtype not in (torch.float32, torch.float64):
            raise ValueError(
                f"{type(self).__name__}: dtype must be torch.float32 or torch.float64, got {self.dtype}"
            )
        self._sum_tree = _TensorTree(self._max_capacity, "sum", self.dtype)
        self._min_tree = _TensorTree(self._max_capacity, "min", self.dtype)
        self._max_priority = None


class DPPSampler(TensorPrioritizedSampler):
    """Replay batches chosen by DPP for diversity over an embedding and for quality (paper Eq. 6-9).

    Each :meth:`sample` draws a uniform candidate pool of ``pool_factor * batch_size`` storage entries
    (with replacement, as :class:`~torchrl.data.RandomSampler` draws), reads their embedding (any entry of the
    storage: a state or position, a stored latent ``z``, a trajectory segment; any shape, flattened) and their
    quality, and returns the ``batch_size`` entries that one greedy MAP (:func:`greedy_map`, Chen et al.
    2018) picks on the pool's kernel ``L_ij = exp(beta r_i) S_ij exp(beta r_j)``: Eq. (6) with the quality
    weights of Eq. (8), ``beta = theta / (2 (1 - theta))``, ``r`` the qualities scaled within the pool
    (:func:`scale_quality`) and ``S`` the similarity of the embeddings. ``theta = 0`` is diversity alone
    (quality only breaks ties); towards 1 the batch approaches the pool's top ``batch_size`` by quality.
    When the greedy runs out of candidates with a gain above ``1e-5`` times the largest (duplicates in the
    pool: a storage smaller than the pool; a cosine similarity of fewer dimensions than the batch;
    qualities so spread that the weights of the worst candidates vanish), the last slots are filled by quality, best
    first, among the candidates not picked: :attr:`num_greedy` says how many the greedy chose.

    Quality is a storage entry (``quality_key``, e.g. ``("next", "reward")``), or, with ``quality_key=None``
    (the default), the priority :meth:`update_priority` stored: the sampler is a
    :class:`~torchrl.data.PrioritizedSampler` (a :class:`TensorPrioritizedSampler`) in all but how it
    samples, so a
    :class:`~torchrl.data.TensorDictReplayBuffer` feeds it TD errors through
    ``rb.update_tensordict_priority(batch)`` after a loss wrote ``"td_error"`` into the batch, new entries
    get the largest priority seen (PER's rule), and its priorities are in :meth:`state_dict`. The priority
    stored is ``|td_error| + 1e-8`` (``alpha = 1``); the batch carries no importance weights, since a DPP
    draw has no per-item probability to correct for.

    The storage must be a one-dimensional tensordict storage (:class:`~torchrl.data.LazyTensorStorage`,
    :class:`~torchrl.data.LazyMemmapStorage`); only the two entries are read from it for the pool. The
    RBF similarity's default lengthscale is the pool's median distance times ``batch_size ** (-1 / d)``
    (``d`` the embedding's size): about how far apart ``batch_size`` points spread over the pool lie; a
    wider kernel runs out of rank long before ``batch_size`` picks. One sample at ``batch_size = 256``
    costs about 5 ms with ``pool_factor = 2`` and 12 ms with ``4`` on one CPU thread
    (``benchmarks/dpp_replay_speed.py``).

    Args:
        max_capacity: the buffer's capacity (the size of the priority trees), at least the storage's.
        embedding_key: the storage entry the diversity is measured on.

    Keyword Args:
        quality_key: the storage entry holding one scalar quality per entry, or ``None`` (default) for the
            priorities of :meth:`update_priority` (TD errors).
        theta: the quality-diversity trade-off, in ``[0, 1)``; the paper's ``0.5`` by default.
        pool_factor: candidates per batch entry, an int ``>= 1`` (``1``: the pool is the batch, a
            uniform sample). Defaults to ``4``.
        similarity: ``"rbf"`` (default): ``S_ij = exp(-|x_i - x_j|^2 / (2 h^2))``, for states and positions,
            where nearness means similarity; ``"cosine"``: the angle between embeddings, as
            :func:`select` compares them (for learned codes such as a trajectory VAE's ``z``).
        lengthscale: ``h`` of the RBF similarity, in the embedding's units; ``None`` (default) takes the
            median distance between the pool's candidates (the median heuristic), per batch.
        quality_scale: how qualities become ``r`` within the pool, see :func:`scale_quality`.
        reduction: how the priorities of a multi-step entry are reduced, as for
            :class:`~torchrl.data.PrioritizedSampler` (``"max"``, ``"min"``, ``"mean"``, ``"median"``).

    Raises:
        ValueError: on an argument out of range, naming it; at sampling, on a storage or an entry it cannot
            read (naming the key), or on a non-finite embedding or quality.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from torchrl_htse.dpp import DPPSampler
        >>> _ = torch.manual_seed(0)
        >>> rb = TensorDictReplayBuffer(
        ...     storage=LazyTensorStorage(1000), sampler=DPPSampler(1000, "observation"), batch_size=32
        ... )
        >>> _ = rb.extend(TensorDict(observation=torch.randn(1000, 3), batch_size=[1000]))
        >>> batch = rb.sample()
        >>> batch.batch_size, batch["index"].unique().numel()  # 32 distinct entries
        (torch.Size([32]), 32)
        >>> batch["td_error"] = batch["observation"].norm(dim=-1)  # as a loss writes it
        >>> rb.update_tensordict_priority(batch)  # the quality of the next draws
    """

    def __init__(
        self,
        max_capacity: int,
        embedding_key: NestedKey,
        *,
        quality_key: NestedKey | None = None,
        theta: float = 0.5,
        pool_factor: int = 4,
        similarity: Similarity = "rbf",
        lengthscale: float | None = None,
        quality_scale: QualityScale = "standardize",
        reduction: str = "max",
    ) -> None:
        max_capacity = check_int(type(self).__name__, "max_capacity", max_capacity, 1)
        if reduction not in ("max", "min", "mean", "median"):
            raise ValueError(
                f"{type(self).__name__}: reduction must be one of max, min, mean, median, got {reduction!r}"
            )
        options = _check_options(
            type(self).__name__,
            embedding_key=embedding_key,
            quality_key=quality_key,
            theta=theta,
            pool_factor=pool_factor,
            similarity=similarity,
            lengthscale=lengthscale,
            quality_scale=quality_scale,
        )
        super().__init__(max_capacity, alpha=1.0, beta=0.0, eps=1e-8, reduction=reduction)
        self.embedding_key: NestedKey = options["embedding_key"]
        self.quality_key: NestedKey | None = options["quality_key"]
        self.theta: float = options["theta"]
        self.pool_factor: int = options["pool_factor"]
        self.similarity: Similarity = options["similarity"]
        self.lengthscale: float | None = options["lengthscale"]
        self.quality_scale: QualityScale = options["quality_scale"]
        #: how many of the last batch the greedy chose; the rest were filled by quality. None before a sample.
        self.num_greedy: int | None = None

    # -- sampling ------------------------------------------------------------------------------------
    @torch.no_grad()
    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        """``batch_size`` storage indices chosen by the DPP from a uniform pool, and an empty info dict."""
        owner = type(self).__name__
        batch_size = check_int(owner, "batch_size", batch_size, 1)
        entries = self._entries(storage)
        n = len(storage)
        if n == 0:
            raise RuntimeError(f"{owner}: cannot sample from an empty storage")
        pool = torch.randint(n, (self.pool_factor * batch_size,), generator=self._rng)
        if self.pool_factor == 1:
            self.num_greedy = 0
            return pool, {}
        embedding = self._read(entries, self.embedding_key, pool, "embedding_key")
        embedding = embedding.reshape(pool.numel(), -1)
        if self.quality_key is None:
            quality = torch.as_tensor(self._sum_tree[pool]).reshape(-1)
        else:
            quality = self._read(entries, self.quality_key, pool, "quality_key")
            if quality[0].numel() != 1:
                raise ValueError(
                    f"{owner}: quality_key {self.quality_key!r} must hold one scalar per entry, got entries "
                    f"of shape {tuple(quality.shape[1:])}"
                )
            quality = quality.reshape(-1)
        picks = self._select(embedding, quality, batch_size)
        return pool[picks.to(pool.device)], {}

    def _entries(self, storage: Storage) -> TensorDictBase:
        """The storage's tensordict of all entries (read by key, so only the two entries are copied)."""
        owner = type(self).__name__
        entries = getattr(storage, "_storage", None)
        if not isinstance(entries, TensorDictBase) and len(storage) > 0:
            raise ValueError(
                f"{owner} needs a tensordict storage (LazyTensorStorage, LazyMemmapStorage), got "
                f"{type(storage).__name__}"
            )
        if getattr(storage, "ndim", 1) != 1:
            raise ValueError(f"{owner} needs a one-dimensional storage, got storage.ndim = {storage.ndim}")
        return entries

    def _read(self, entries: TensorDictBase, key: NestedKey, pool: torch.Tensor, name: str) -> torch.Tensor:
        owner = type(self).__name__
        value = entries.get(key, None)
        if value is None:
            raise ValueError(
                f"{owner}: {name} {key!r} is not in the storage (its entries: {list(entries.keys(True, True))})"
            )
        value = value[pool.to(value.device)]
        if value.dtype == torch.bool or value.is_complex():
            raise ValueError(f"{owner}: {name} {key!r} must be real numbers, got dtype {value.dtype}")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise ValueError(f"{owner}: {name} {key!r} holds NaN or inf in the sampled pool")
        return value

    def _select(self, embedding: torch.Tensor, quality: torch.Tensor, k: int) -> torch.Tensor:
        """``k`` positions in the pool: the greedy MAP picks on the pool's kernel, then the quality fill."""
        r = scale_quality(quality.to(torch.float64), self.quality_scale)
        kernel = self._pool_kernel(embedding, r, k)
        # the similarities are float32: gains under its threshold are rounding, not diversity
        picks = greedy_map(kernel, k, eps=SELECT_EPS[torch.float32], check=False)
        self.num_greedy = picks.numel()
        if picks.numel() < k:
            taken = torch.zeros(r.numel(), dtype=torch.bool, device=r.device)
            taken[picks.to(r.device)] = True
            by_quality = torch.argsort(r.masked_fill(taken, float("-inf")), descending=True, stable=True)
            picks = torch.cat([picks.to(r.device), by_quality[: k - picks.numel()]])
        return picks

    def _pool_kernel(self, embedding: torch.Tensor, r: torch.Tensor, k: int) -> torch.Tensor:
        """``exp(beta r_i) S_ij exp(beta r_j)`` on the pool, Eq. (6) with Eq. (8)'s weights, in float64.

        The similarities are computed in float32 (``S_ij`` to float32's precision is all the greedy
        needs), the kernel in float64. The weights are shifted so that the largest is 1: that scales the
        kernel by a constant, which no determinant ratio notices, and keeps it finite for ``theta`` near 1;
        the greedy's gain threshold is then relative to the largest diagonal entry. RBF similarities under
        ``1e-6`` are set to 0: left in, the far pairs' ``exp(-d^2 / 2 h^2)`` and the greedy's products of
        them underflow into subnormal numbers, on which its arithmetic runs many times slower.
        """
        x = embedding.to(torch.float32)
        if self.similarity == "rbf":
            dist2 = torch.cdist(x, x).square_()
            if self.lengthscale is not None:
                h2 = self.lengthscale**2
            else:
                h2 = float(dist2[:_MEDIAN_ROWS].median())
                if h2 <= 0:  # most of the pool repeats one entry: any positive lengthscale separates the rest
                    h2 = float(dist2.max()) or 1.0
                # k points spread over the pool lie about median / k^(1/d) apart: a wider kernel would run out
                # of rank (gains under eps) long before k picks
                h2 *= k ** (-2.0 / x.shape[-1])
            # exp(-14) is under the floor: clamping first keeps exp itself off subnormal results too
            log_similarity = dist2.mul_(-0.5 / h2).clamp_min_(-14.0)
            similarity = torch.nn.functional.threshold_(log_similarity.exp_(), _SIMILARITY_FLOOR, 0.0)
            similarity.diagonal().fill_(1.0)
        else:
            unit = normalize_embedding(x)
            similarity = unit @ unit.T
        kernel = similarity.to(torch.float64)
        beta = theta_to_beta(self.theta)
        if beta > 0:
            weight = torch.exp(beta * (r.to(torch.float64) - r.max()))
            kernel.mul_(weight.unsqueeze(-1)).mul_(weight.unsqueeze(-2))
        return kernel

    # -- state ---------------------------------------------------------------------------------------
    def _options(self) -> dict[str, Any]:
        return {
            "embedding_key": self.embedding_key,
            "quality_key": self.quality_key,
            "theta": self.theta,
            "pool_factor": self.pool_factor,
            "similarity": self.similarity,
            "lengthscale": self.lengthscale,
            "quality_scale": self.quality_scale,
        }

    def state_dict(self) -> dict[str, Any]:
        """The priorities (:class:`~torchrl.data.PrioritizedSampler`'s trees) and the DPP options."""
        return {**super().state_dict(), "dpp": self._options()}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restores the priorities and the DPP options of :meth:`state_dict`."""
        owner = type(self).__name__
        options = state_dict.get("dpp")
        if not isinstance(options, dict) or set(options) != set(self._options()):
            raise ValueError(
                f"{owner}.load_state_dict: state_dict must hold the 'dpp' options of a {owner}.state_dict() "
                f"({sorted(self._options())}), got {options!r}"
            )
        options = _check_options(owner, **options)  # before anything is changed
        super().load_state_dict(state_dict)
        for name, value in options.items():
            setattr(self, name, value)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(embedding_key={self.embedding_key!r}, quality_key={self.quality_key!r}, "
            f"theta={self.theta}, pool_factor={self.pool_factor}, similarity={self.similarity!r})"
        )
