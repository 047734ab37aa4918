"""Where an HTSE population's successful agents come from and where they go, from the selection records.

Reads ``selections.json`` of one or more HTSE run directories and counts, between consecutive
selections (one interval of M iterations):

* how many successful agents the DPP was shown and how many it kept;
* of the agents mutated at a selection (fresh z-aligned policies), how many are successful at the next;
* of the kept agents that were not successful, how many are at the next;
* of the kept successful agents, how many are no longer successful at the next.

An agent counts as successful when its deterministic evaluation return at the selection is above
``--success-return`` (default -70: on POINT agents that reach the goal score -25 to -60, agents
trapped at the wall about -137).

    python benchmarks/selection_flow.py benchmarks/results/compare_point/runs/HTSE/seed*/*/

Prints the counts per run and in total, and writes them as JSON with ``--out``.
"""

from __future__ import annotations

import argparse
import itertools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

COUNTS = (
    "selections",
    "successful_shown",
    "successful_kept",
    "fresh",
    "fresh_became_successful",
    "kept_unsuccessful",
    "kept_unsuccessful_became_successful",
    "kept_successful",
    "kept_successful_lost",
)


def selection_flow(events: Sequence[dict[str, Any]], success_return: float) -> dict[str, int]:
    """The counts of the module docstring for one run's selection events (in iteration order).

    Examples:
        >>> a = {"kept": [0, 1], "mutated": [2], "returns": [-30.0, -140.0, -30.0]}
        >>> b = {"kept": [0, 2], "mutated": [1], "returns": [-140.0, -30.0, -35.0]}
        >>> flow = selection_flow([a, b], success_return=-70)
        >>> flow["successful_shown"], flow["successful_kept"], flow["kept_successful_lost"]
        (4, 2, 1)
        >>> flow["kept_unsuccessful_became_successful"], flow["fresh_became_successful"]
        (1, 1)
    """
    counts = dict.fromkeys(COUNTS, 0)
    counts["selections"] = len(events)
    for event in events:
        kept = set(event["kept"])
        successful = [r > success_return for r in event["returns"]]
        counts["successful_shown"] += sum(successful)
        counts["successful_kept"] += sum(successful[i] for i in kept)
    for before, after in itertools.pairwise(events):
        kept = set(before["kept"])
        for agent, return_before in enumerate(before["returns"]):
            now = after["returns"][agent] > success_return
            if agent not in kept:
                counts["fresh"] += 1
                counts["fresh_became_successful"] += now
            elif return_before > success_return:
                counts["kept_successful"] += 1
                counts["kept_successful_lost"] += not now
            else:
                counts["kept_unsuccessful"] += 1
                counts["kept_unsuccessful_became_successful"] += now
    return counts


def load_events(run: Path) -> list[dict[str, Any]]:
    """The selection events of a run directory, in iteration order."""
    path = run / "selections.json"
    if not path.exists():
        raise FileNotFoundError(f"runs: {str(run)!r} holds no selections.json (is it an HTSE run directory?)")
    return sorted(json.loads(path.read_text()), key=lambda e: e["iteration"])


def main(argv: list[str] | None = None) -> dict[str, dict[str, int]]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="HTSE run directories")
    parser.add_argument(
        "--success-return", type=float, default=-70.0, help="success threshold (default: -70)"
    )
    parser.add_argument("--out", type=Path, default=None, help="also write the counts as JSON here")
    args = parser.parse_args(argv)
    result = {str(run): selection_flow(load_events(run), args.success_return) for run in args.runs}
    result["total"] = {k: sum(flow[k] for flow in result.values()) for k in COUNTS}
    width = max(len(k) for k in COUNTS)
    for name, flow in result.items():
        print(name)
        for k in COUNTS:
            print(f"  {k:<{width}} {flow[k]}")
    if args.out is not None:
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
