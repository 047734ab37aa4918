"""Speed of the fast greedy MAP (``greedy_map``) against the brute-force greedy, and of ``select``.

Grid of issue 3: N in {10, 100, 1000, 5000}, k in {5, 50, 200} (k <= N), float32 and float64, plus
the goal point N=2000, k=100. The brute-force greedy costs about ``N k^4`` operations; it is run
only where its predicted time is under ``--naive-budget`` seconds (cells run cheapest first, and
the prediction scales the largest measured time by ``N k^4``); the goal cell is always measured. Goals: >= 100x the brute force at N=2000, k=100, and under 1 ms at
N=10, k=5.

Also compares ``greedy_map`` with a plain NumPy incremental-Cholesky greedy (the textbook fast
greedy MAP, written below) at N=2000, k=100 and N=5000, k=200, float32 and float64: both times,
their ratio (NumPy time / ``greedy_map`` time: >= 1 means ``greedy_map`` is at least as fast) and
whether the picks are identical. NumPy's BLAS gets the same thread count as torch (``--threads``,
through ``OPENBLAS_NUM_THREADS`` etc., unless already set): with OpenBLAS's default of one thread
per core it spins against any other load on the machine and its times are meaningless.

Prints a table and writes ``benchmarks/results/dpp_speed.json``.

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
import json  # noqa: E402
import pathlib  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402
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
NUMPY_CELLS = ((2000, 100), (5000, 200))  # N, k of the comparison with the plain NumPy greedy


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
    """``greedy_map`` against :func:`numpy_greedy_map` on the same kernel, timed alternately."""
    out = []
    for n, k in NUMPY_CELLS:
        for dtype in (np.float32, np.float64):
            kernel = numpy_kernel(n, k, dtype, seed=n + k)
            tensor = torch.from_numpy(kernel)
            expected = numpy_greedy_map(kernel, k)
            picks = greedy_map(tensor, k).tolist()
            numpy_times, ours_times = [], []
            for _ in range(args.numpy_rounds):  # alternate, so that load on the machine hits both
                numpy_times.append(timed(lambda kernel=kernel, k=k: numpy_greedy_map(kernel, k), CPU, 0.0, 3))
                ours_times.append(timed(lambda tensor=tensor, k=k: greedy_map(tensor, k), CPU, 0.0, 3))
            numpy_s, ours_s = statistics.median(numpy_times), statistics.median(ours_times)
            row = {
                "dtype": np.dtype(dtype).name,
                "N": n,
                "k": k,
                "numpy_s": numpy_s,
                "greedy_map_s": ours_s,
                "ratio": numpy_s / ours_s,
                "same_picks": picks == expected,
            }
            out.append(row)
            print(
                f"{row['dtype']:>8} {n:>5} {k:>4} {numpy_s * 1e3:>10.2f} {ours_s * 1e3:>15.2f} "
                f"{row['ratio']:>7.2f} {'yes' if row['same_picks'] else 'NO':>10}"
            )
    return out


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
        f"\n{'dtype':>8} {'N':>5} {'k':>4} {'numpy (ms)':>10} {'greedy_map (ms)':>15} {'ratio':>7} {'same picks':>10}"
    )
    numpy_rows = compare_numpy(args)

    def find(n: int, k: int, dtype: str) -> dict:
        return next((r for r in rows if (r["N"], r["k"], r["dtype"]) == (n, k, dtype)), {})

    goals = {}
    for dtype in ("float32", "float64"):
        speedup = find(*GOAL_SPEEDUP[:2], dtype).get("speedup")
        small = find(*GOAL_SMALL[:2], dtype)["fast_s"]
        goals[dtype] = {
            "speedup_at_N2000_k100": speedup,
            "speedup_goal_met": None if speedup is None else speedup >= GOAL_SPEEDUP[2],
            "fast_s_at_N10_k5": small,
            "small_goal_met": small < GOAL_SMALL[2],
        }
    return {
        "meta": {
            "torch": torch.__version__,
            "device": str(device),
            "threads": args.threads,
            "python": platform.python_version(),
            "timing": "median wall time per call after one warm-up; brute force: one call",
            "quick": args.quick,
            "numpy": np.__version__,
            "numpy_blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
            "numpy_timing": "median over --numpy-rounds rounds, each the median of 3 calls after a warm-up, "
            "NumPy and greedy_map alternating; ratio = numpy_s / greedy_map_s",
        },
        "rows": rows,
        "numpy_comparison": numpy_rows,
        "htse_calls": htse,
        "goals": goals,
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
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--quick", action="store_true", help="a small grid, for a smoke run")
    parser.add_argument("--out", type=pathlib.Path, default=RESULTS)
    args = parser.parse_args()

    print(f"{'dtype':>8} {'N':>5} {'k':>4} {'fast (ms)':>10} {'brute force (ms)':>20} {'speedup':>9}")
    result = run(args)
    print()
    for call in result["htse_calls"]:
        print(f"{call['call']:>32}: {call['time_s'] * 1e3:.3f} ms")
    print()
    verdict = {True: "met", False: "NOT met", None: "not measured"}
    for dtype, goal in result["goals"].items():
        speedup = goal["speedup_at_N2000_k100"]
        print(
            f"{dtype}: N=2000 k=100 {'-' if speedup is None else f'{speedup:.0f}x'} "
            f"(goal >= 100x: {verdict[goal['speedup_goal_met']]}); "
            f"N=10 k=5 {goal['fast_s_at_N10_k5'] * 1e3:.3f} ms (goal < 1 ms: {verdict[goal['small_goal_met']]})"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    shown = args.out.relative_to(REPO) if args.out.resolve().is_relative_to(REPO) else args.out
    print(f"\nwrote {shown}")


if __name__ == "__main__":
    main()
