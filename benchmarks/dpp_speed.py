"""Speed of the fast greedy MAP (``greedy_map``) against the brute-force greedy, and of ``select``.

Grid of issue 3: N in {10, 100, 1000, 5000}, k in {5, 50, 200} (k <= N), float32 and float64, plus
the goal point N=2000, k=100. The brute-force greedy costs about ``N k^4`` operations; it is run
only where its predicted time is under ``--naive-budget`` seconds (cells run cheapest first, and
the prediction scales the largest measured time by ``N k^4``); the goal cell is always measured. Goals: >= 100x the brute force at N=2000, k=100, and under 1 ms at
N=10, k=5.

Also compares ``greedy_map`` with a plain NumPy incremental-Cholesky greedy (the textbook fast
greedy MAP, written below, without any input check) at N=100, k=5 (a population's own size, where
per-call overhead dominates), N=2000, k=100 and N=5000, k=200, float32 and float64, with its kernel
checks (``check=True``, the default) and without (``check=False``): the times, their ratio (NumPy
time / ``greedy_map`` time: >= 1 means ``greedy_map`` is at least as fast) and whether the picks are
identical. Goals: ratio >= 1 without the checks, >= 1 / 1.3 with them, at N=100, k=5 and at
N=5000, k=200 in float64. NumPy's BLAS gets the same thread count as torch (``--threads``, through
``OPENBLAS_NUM_THREADS`` etc., unless already set): with OpenBLAS's default of one thread per core
it spins against any other load on the machine and its times are meaningless.

Prints the tables and writes ``benchmarks/results/dpp_speed.json`` (with the commit measured) and
its page ``docs/generated/dpp_speed.md``.

Run: ``python benchmarks/dpp_speed.py [--threads 1] [--naive-budget 30] [--quick] [--device cpu]``
"""

from __future__ import annotations

import os
import sys


def _threads_from_argv(argv: list[str]) -> str:
    """The ``--threads`` value, read before NumPy (imported by torch) starts its BLAS threads."""
    for i, arg in enumerate(argv):
        if arg.startswith("--threads="):
            return arg.split("=", 1)[1]
        if arg == "--threads" and i + 1 < len(argv):
            return argv[i + 1]
    return "1"


for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, _threads_from_argv(sys.argv[1:]))

import argparse  # noqa: E402
import pathlib  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
from _results import measured_commit, write_results  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from torchrl_htse.dpp import DPPSelect, greedy_map, select  # noqa: E402
from torchrl_htse.dpp._reference import naive_greedy_map  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results" / "dpp_speed.json"
GRID_N = (10, 100, 1000, 5000)
GRID_K = (5, 50, 200)
GOAL_SPEEDUP = (2000, 100, 100.0)  # N, k, at least this many times faster than the brute force
GOAL_SMALL = (10, 5, 1e-3)  # N, k, under this many seconds
CALIBRATION_UNITS = 1e8  # N k^4 from which the brute force's time is its quartic term
NUMPY_CELLS = ((100, 5), (2000, 100), (5000, 200))  # N, k of the comparison with the plain NumPy greedy
#: (N, k, dtype) of the NumPy goals: greedy_map at least as fast unchecked, within 1.3x checked
NUMPY_GOALS = ((100, 5, "float32"), (100, 5, "float64"), (5000, 200, "float64"))
CHECKED_SLOWDOWN = 1.3
#: the code this benchmark measures: the commit is marked dirty only for uncommitted changes to it
MEASURED = ("torchrl_htse/dpp", "benchmarks/dpp_speed.py")


def timed(fn: Callable[[], object], device: torch.device, min_time: float, max_reps: int = 2000) -> float:
    """Median wall time of ``fn`` in seconds, after one warm-up call, over at least ``min_time`` seconds."""

    def once() -> float:
        start = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        return time.perf_counter() - start

    once()
    times, total = [], 0.0
    while (total < min_time or len(times) < 3) and len(times) < max_reps:
        times.append(once())
        total += times[-1]
    return statistics.median(times)


def random_kernel(n: int, k: int, dtype: torch.dtype, device: torch.device, seed: int) -> torch.Tensor:
    """A PSD kernel of rank ``min(n, max(2 k, 64))``: enough that no run stops early."""
    g = torch.Generator().manual_seed(seed)
    factor = torch.randn(n, min(n, max(2 * k, 64)), generator=g, dtype=torch.float64)
    kernel = factor @ factor.T / factor.shape[1]
    return ((kernel + kernel.T) / 2).to(dtype=dtype, device=device)


def numpy_greedy_map(kernel: np.ndarray, k: int, eps: float = 1e-10) -> list[int]:
    """The textbook fast greedy MAP (Chen et al., 2018) in plain NumPy: the reference to beat.

    ``d2`` holds each item's gain, row ``t`` of ``c`` the ``t``-th Cholesky column for every item.
    """
    n = kernel.shape[0]
    d2 = np.diag(kernel).copy()
    c = np.zeros((k, n), dtype=kernel.dtype)
    picks: list[int] = []
    for t in range(k):
        j = int(np.argmax(d2))
        if not d2[j] > eps:
            break
        picks.append(j)
        if t + 1 == k:
            break
        e = (kernel[j] - c[:t, j] @ c[:t]) / np.sqrt(d2[j])
        c[t] = e
        d2 -= e * e
        d2[j] = -np.inf
    return picks


def numpy_kernel(n: int, k: int, dtype: np.dtype, seed: int) -> np.ndarray:
    """``X X^T / d + 1e-3 I`` with ``X`` of shape ``[n, d]``, ``d = max(2 k, 64)``: rank ``n``, well spread."""
    factor = np.random.default_rng(seed).standard_normal((n, max(2 * k, 64)))
    return (factor @ factor.T / factor.shape[1] + 1e-3 * np.eye(n)).astype(dtype)


def compare_numpy(args: argparse.Namespace) -> list[dict]:
    """``greedy_map``, checked and unchecked, against :func:`numpy_greedy_map` on the same kernel.

    The three take turns in every round, so that load on the machine hits all of them; each round
    times each at least ``--numpy-round-time`` seconds (and 3 calls).
    """
    out = []
    for n, k in NUMPY_CELLS:
        for dtype in (np.float32, np.float64):
            kernel = numpy_kernel(n, k, dtype, seed=n + k)
            tensor = torch.from_numpy(kernel)
            expected = numpy_greedy_map(kernel, k)
            fns = {
                None: lambda kernel=kernel, k=k: numpy_greedy_map(kernel, k),
                True: lambda tensor=tensor, k=k: greedy_map(tensor, k),
                False: lambda tensor=tensor, k=k: greedy_map(tensor, k, check=False),
            }
            times: dict[bool | None, list[float]] = {check: [] for check in fns}
            for _ in range(args.numpy_rounds):
                for check, fn in fns.items():
                    times[check].append(timed(fn, CPU, args.numpy_round_time, max_reps=100_000))
            numpy_s = statistics.median(times[None])
            for check in (True, False):
                ours_s = statistics.median(times[check])
                row = {
                    "dtype": np.dtype(dtype).name,
                    "N": n,
                    "k": k,
                    "check": check,
                    "numpy_s": numpy_s,
                    "greedy_map_s": ours_s,
                    "ratio": numpy_s / ours_s,
                    "same_picks": greedy_map(tensor, k, check=check).tolist() == expected,
                }
                out.append(row)
                print(
                    f"{row['dtype']:>8} {n:>5} {k:>4} {check!s:>6} {numpy_s * 1e3:>10.4f} "
                    f"{ours_s * 1e3:>15.4f} {row['ratio']:>7.2f} {'yes' if row['same_picks'] else 'NO':>10}"
                )
    return out


def numpy_goals(numpy_rows: list[dict]) -> list[dict]:
    """The NumPy goals: ratio >= 1 unchecked and >= 1 / CHECKED_SLOWDOWN checked, at NUMPY_GOALS."""
    goals = []
    for row in numpy_rows:
        if (row["N"], row["k"], row["dtype"]) in NUMPY_GOALS:
            target = 1.0 if not row["check"] else 1.0 / CHECKED_SLOWDOWN
            goals.append(
                {
                    "goal": f"numpy_s / greedy_map_s >= {target:.3g} at N={row['N']} k={row['k']} "
                    f"{row['dtype']} check={row['check']}",
                    "value": row["ratio"],
                    "met": row["ratio"] >= target and row["same_picks"],
                }
            )
    return goals


CPU = torch.device("cpu")


def run(args: argparse.Namespace) -> dict:
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if args.quick:
        cells = [(10, 5), (100, 5), (100, 50), (1000, 50)]
    else:
        cells = sorted({(n, k) for n in GRID_N for k in GRID_K if k <= n} | {GOAL_SPEEDUP[:2]})
    cells.sort(key=lambda cell: cell[0] * cell[1] ** 4)  # cheapest brute force first: it calibrates
    rows = []
    for dtype in (torch.float32, torch.float64):
        cost_per_unit = None  # brute-force seconds per N k^4, from the largest cell measured so far
        for n, k in cells:
            kernel = random_kernel(n, k, dtype, device, seed=n + k)
            fast = timed(lambda kernel=kernel, k=k: greedy_map(kernel, k), device, args.min_time)
            picks = greedy_map(kernel, k)
            assert picks.numel() == k, "the benchmark kernel must not stop early"
            units = n * k**4
            row = {"dtype": str(dtype).removeprefix("torch."), "N": n, "k": k, "fast_s": fast}
            over_budget = cost_per_unit is not None and cost_per_unit * units > args.naive_budget
            if over_budget and (n, k) != GOAL_SPEEDUP[:2]:  # the goal cell is always measured
                row.update(naive_s=None, naive_predicted_s=cost_per_unit * units, speedup=None)
            else:
                start = time.perf_counter()
                expected, _ = naive_greedy_map(kernel, k)
                naive = time.perf_counter() - start
                if units >= CALIBRATION_UNITS:  # below, per-step overhead hides the N k^4 term
                    cost_per_unit = naive / units
                row.update(naive_s=naive, speedup=naive / fast, same_picks=expected == picks.tolist())
            rows.append(row)
            print_row(row)
    rows.sort(key=lambda r: (r["dtype"], r["N"], r["k"]))

    # HTSE's own call: a population of 10, keep 5, embeddings of size 8.
    htse = []
    quality, embedding = torch.randn(10, device=device), torch.randn(10, 8, device=device)
    population = TensorDict(embedding=embedding, quality=quality, batch_size=[10])
    module = DPPSelect(k=5)
    for name, fn in (
        ("select(N=10, k=5, d=8)", lambda: select(quality, embedding, 5)),
        ("DPPSelect on a [10] tensordict", lambda: module(population)),
    ):
        htse.append({"call": name, "time_s": timed(fn, device, args.min_time)})

    print(
        f"\n{'dtype':>8} {'N':>5} {'k':>4} {'check':>6} {'numpy (ms)':>10} {'greedy_map (ms)':>15} "
        f"{'ratio':>7} {'same picks':>10}"
    )
    numpy_rows = compare_numpy(args)

    def find(n: int, k: int, dtype: str) -> dict:
        return next((r for r in rows if (r["N"], r["k"], r["dtype"]) == (n, k, dtype)), {})

    goals = numpy_goals(numpy_rows)
    (n_speedup, k_speedup, speedup_goal), (n_small, k_small, small_goal) = GOAL_SPEEDUP, GOAL_SMALL
    for dtype in ("float32", "float64"):
        speedup = find(n_speedup, k_speedup, dtype).get("speedup")
        small = find(n_small, k_small, dtype)["fast_s"]
        goals.append(
            {
                "goal": f">= {speedup_goal:.0f}x the brute force at N={n_speedup} k={k_speedup} {dtype}",
                "value": speedup,
                "met": None if speedup is None else speedup >= speedup_goal,
            }
        )
        goals.append(
            {
                "goal": f"under {small_goal * 1e3:g} ms at N={n_small} k={k_small} {dtype} (s)",
                "value": small,
                "met": small < small_goal,
            }
        )
    return {
        "device": str(device),
        "quick": args.quick,
        "timing": "median wall time per call after one warm-up; brute force: one call",
        "numpy": np.__version__,
        "numpy_blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
        "numpy_timing": f"median over {args.numpy_rounds} rounds, each the median of the calls in "
        f"{args.numpy_round_time:g} s (at least 3) after a warm-up, NumPy, greedy_map and "
        "greedy_map(check=False) taking turns; ratio = numpy_s / greedy_map_s",
        "numpy_comparison": numpy_rows,
        "goals": goals,
        "htse_calls": htse,
        "rows": rows,
    }


def print_row(row: dict) -> None:
    if row["naive_s"] is None:
        naive, speedup = f"skipped (~{row['naive_predicted_s']:.0f} s)", "-"
    else:
        naive, speedup = f"{row['naive_s'] * 1e3:.1f}", f"{row['speedup']:.0f}x"
    print(
        f"{row['dtype']:>8} {row['N']:>5} {row['k']:>4} {row['fast_s'] * 1e3:>10.3f} {naive:>20} {speedup:>9}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: steadier numbers)")
    parser.add_argument(
        "--naive-budget", type=float, default=30.0, help="skip brute force predicted over this (s)"
    )
    parser.add_argument("--min-time", type=float, default=0.3, help="seconds of repeats per fast timing")
    parser.add_argument("--numpy-rounds", type=int, default=7, help="rounds of the NumPy comparison")
    parser.add_argument(
        "--numpy-round-time", type=float, default=0.05, help="seconds of calls per timing in a NumPy round"
    )
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--quick", action="store_true", help="a small grid, for a smoke run")
    parser.add_argument("--out", type=pathlib.Path, default=RESULTS)
    args = parser.parse_args()

    print(f"{'dtype':>8} {'N':>5} {'k':>4} {'fast (ms)':>10} {'brute force (ms)':>20} {'speedup':>9}")
    commit = measured_commit(MEASURED)  # before the run: what was measured, whatever changes during it
    result = run(args)
    print()
    for call in result["htse_calls"]:
        print(f"{call['call']:>32}: {call['time_s'] * 1e3:.3f} ms")
    print()
    verdict = {True: "met", False: "NOT met", None: "not measured"}
    for goal in result["goals"]:
        value = "-" if goal["value"] is None else f"{goal['value']:.3g}"
        print(f"{goal['goal']}: {value} ({verdict[goal['met']]})")
    rows = result.pop("rows")
    write_results(args.out, "dpp_speed", rows, commit=commit, **result)


if __name__ == "__main__":
    main()
