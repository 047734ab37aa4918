"""Where the runs of a study execute: threads of this process, each waiting on its recipe, or Ray tasks."""

from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any, Protocol

from torchrl_htse._cores import usable_cores
from torchrl_htse._validation import check_positive, check_positive_int

from ._execute import Attempt, run_attempt
from ._spec import RunSpec


class Backend(Protocol):
    """Starts attempts at runs; :func:`~torchrl_htse.study.run_study` keeps ``capacity()`` of them in flight."""

    def __enter__(self) -> Backend: ...

    def __exit__(self, *exc: object) -> None: ...

    def capacity(self) -> int:
        """How many runs can run at once now."""
        ...

    def submit(self, spec: RunSpec, root: Path, python: str, attempt: int) -> Future[Attempt]:
        """Start one attempt at ``spec``; the future holds its :class:`Attempt` or its error."""
        ...

    def describe(self) -> dict[str, Any]:
        """What the runs ran on, for the study's records (``jobs``, ``nodes``, ...)."""
        ...


class LocalBackend:
    """Every run a subprocess of this machine, ``jobs`` at a time.

    With several jobs each run gets its share of the cores as ``OMP_NUM_THREADS`` (unless it is set
    already), which is what a recipe's gradient steps use (``train_threads``).

    Examples:
        >>> LocalBackend(jobs=2).describe()
        {'backend': 'local', 'jobs': 2, 'nodes': 1}
        >>> LocalBackend(jobs=0)
        Traceback (most recent call last):
        ...
        ValueError: jobs must be a positive int, got 0
    """

    def __init__(self, jobs: int = 1) -> None:
        check_positive_int("jobs", jobs)
        self.jobs = jobs
        #: OMP_NUM_THREADS of each run (None: inherited)
        self.threads = (
            None if jobs == 1 or "OMP_NUM_THREADS" in os.environ else max(1, usable_cores() // jobs)
        )
        self._pool: ThreadPoolExecutor | None = None

    def __enter__(self) -> LocalBackend:
        self._pool = ThreadPoolExecutor(max_workers=self.jobs, thread_name_prefix="study")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def capacity(self) -> int:
        return self.jobs

    def submit(self, spec: RunSpec, root: Path, python: str, attempt: int) -> Future[Attempt]:
        if self._pool is None:
            raise RuntimeError("LocalBackend.submit outside `with backend:`")
        return self._pool.submit(run_attempt, spec, str(root), python, attempt, threads=self.threads)

    def describe(self) -> dict[str, Any]:
        return {"backend": "local", "jobs": self.jobs, "nodes": 1}


class RayBackend:
    """Every run a Ray task that reserves ``num_cpus`` CPUs and runs the recipe as its subprocess.

    Ray sets ``OMP_NUM_THREADS`` of each task to its ``num_cpus`` (the recipes set torch's threads
    themselves). Tasks are not retried by Ray: :func:`~torchrl_htse.study.run_study` retries a failed run
    from its checkpoint, whether the recipe failed or its worker died.

    Args:
        address: a running cluster (``"HOST:PORT"`` of its head, or ``"auto"``); None starts a local
            cluster for the study and stops it after. Ignored when this process is already connected.

    Keyword Args:
        num_cpus: CPUs each run reserves.
        local_cpus: CPUs of the local cluster (default: this machine's).

    Examples:
        >>> RayBackend("10.0.0.1:6379", num_cpus=2).address
        '10.0.0.1:6379'
        >>> RayBackend(num_cpus=0)
        Traceback (most recent call last):
        ...
        ValueError: num_cpus must be a finite float > 0, got 0
    """

    def __init__(
        self, address: str | None = None, *, num_cpus: float = 1, local_cpus: int | None = None
    ) -> None:
        if address is not None and (not isinstance(address, str) or not address.strip()):
            raise ValueError(
                f"address must be None (a local cluster) or a cluster's address ('HOST:PORT' of its head, or "
                f"'auto'), got {address!r}"
            )
        check_positive("num_cpus", num_cpus)
        if local_cpus is not None and address is not None:
            raise ValueError(f"local_cpus is for a local cluster (no address), got {local_cpus!r}")
        check_positive_int("local_cpus", local_cpus, allow_none=True)
        self.address = address
        self.num_cpus = num_cpus
        self.local_cpus = local_cpus
        self._owns = False
        self._task: Any = None
        self._nodes = 0

    def __enter__(self) -> RayBackend:
        try:
            import ray
        except ImportError as error:
            raise ImportError("RayBackend needs ray: pip install -e '.[ray]'") from error
        if not ray.is_initialized():
            if self.address is None:
                ray.init(
                    num_cpus=self.local_cpus or os.cpu_count(), include_dashboard=False, log_to_driver=False
                )
            else:
                ray.init(address=self.address, log_to_driver=False)
            self._owns = True
        self._task = ray.remote(run_attempt).options(num_cpus=self.num_cpus, max_retries=0)
        return self

    def __exit__(self, *exc: object) -> None:
        import ray

        if self._owns:
            ray.shutdown()
            self._owns = False

    def capacity(self) -> int:
        """Runs that fit on the cluster's CPUs now (read again each time: a cluster may grow)."""
        import ray

        self._nodes = max(self._nodes, sum(1 for node in ray.nodes() if node.get("Alive")))
        return max(1, int(ray.cluster_resources().get("CPU", 0) // self.num_cpus))

    def submit(self, spec: RunSpec, root: Path, python: str, attempt: int) -> Future[Attempt]:
        if self._task is None:
            raise RuntimeError("RayBackend.submit outside `with backend:`")
        return self._task.remote(spec, str(root), python, attempt).future()

    def describe(self) -> dict[str, Any]:
        return {"backend": "ray", "address": self.address, "num_cpus": self.num_cpus, "nodes": self._nodes}
