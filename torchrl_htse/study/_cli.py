"""The command-line flags of a script that runs a study, and the backend they ask for."""

from __future__ import annotations

import argparse

from ._backends import Backend, LocalBackend, RayBackend

#: ``--ray`` given without an address: start a local cluster
LOCAL_CLUSTER = "local"


def add_study_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add ``--jobs``, ``--ray [ADDRESS]``, ``--num-cpus``, ``--retries`` and ``--no-progress`` to ``parser``.

    Examples:
        >>> parser = add_study_arguments(argparse.ArgumentParser())
        >>> args = parser.parse_args(["--ray", "10.0.0.1:6379", "--num-cpus", "2"])
        >>> args.ray, args.num_cpus, args.retries
        ('10.0.0.1:6379', 2.0, 2)
        >>> parser.parse_args(["--ray"]).ray
        'local'
    """
    group = parser.add_argument_group("where the runs run")
    group.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="runs at a time on this machine (default: 1; more share the cores)",
    )
    group.add_argument(
        "--ray",
        nargs="?",
        const=LOCAL_CLUSTER,
        default=None,
        metavar="ADDRESS",
        help="run each run as a Ray task: on the cluster at ADDRESS (HOST:PORT of its head, or auto), or on a "
        "local cluster started for this call when no address is given",
    )
    group.add_argument(
        "--num-cpus", type=float, default=1.0, help="with --ray: CPUs each run reserves (default: 1)"
    )
    group.add_argument(
        "--retries",
        type=int,
        default=2,
        help="times a failed run is tried again from its checkpoint before it is reported failed (default: 2)",
    )
    group.add_argument("--no-progress", action="store_true", help="no progress bar (the per-run lines stay)")
    return parser


def backend_from_args(args: argparse.Namespace) -> Backend:
    """The backend the flags of :func:`add_study_arguments` ask for.

    Raises:
        ValueError: naming the flag, for ``--jobs`` with ``--ray``, ``--num-cpus`` without it, a negative
            ``--retries``, or a value the backend refuses.

    Examples:
        >>> parser = add_study_arguments(argparse.ArgumentParser())
        >>> backend_from_args(parser.parse_args(["--jobs", "2"])).describe()
        {'backend': 'local', 'jobs': 2, 'nodes': 1}
        >>> backend_from_args(parser.parse_args(["--ray"])).address is None
        True
        >>> backend_from_args(parser.parse_args(["--ray", "--jobs", "2"]))
        Traceback (most recent call last):
        ...
        ValueError: --jobs is for runs on this machine; with --ray, --num-cpus says how many runs share a node
    """
    if args.retries < 0:
        raise ValueError(f"--retries must be an int >= 0, got {args.retries}")
    if args.ray is None:
        if args.num_cpus != 1.0:
            raise ValueError("--num-cpus is for --ray; on this machine --jobs says how many runs share it")
        return LocalBackend(args.jobs)
    if args.jobs != 1:
        raise ValueError(
            "--jobs is for runs on this machine; with --ray, --num-cpus says how many runs share a node"
        )
    return RayBackend(None if args.ray == LOCAL_CLUSTER else args.ray, num_cpus=args.num_cpus)
