"""Where runs lose what they find: every stretch an agent held the goal, and what ended it, from timelines.

Reads each run directory's ``timeline.csv`` and ``selections.json`` and, with
:func:`~torchrl_htse.experiment._timeline.success_spans`, lists every stretch of evaluations in which one
agent was at the goal and how it ended: in training with no selection in between, in the training right
after a selection that kept it, replaced by a selection, or at the end of the run, and the routes it took
while at the goal (a stretch is the goal held, whatever the route; a change of route inside it is counted
apart, ``changed_route_at_the_goal``). Prints a line per run and
writes ``--out`` (JSON: per run, the timeline summary, the spans and the count of each ending).

Run: ``python benchmarks/route_retention.py RUN_DIR [RUN_DIR ...] --out results/<name>/retention.json``
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from _results import write_results

from torchrl_htse.experiment import TIMELINE, read_timeline, timeline_summary
from torchrl_htse.experiment._timeline import SPAN_ENDS, success_spans


def run_row(run_dir: Path) -> dict:
    """One run's spans at the goal, how they ended, and its timeline summary."""
    rows = read_timeline(run_dir / TIMELINE)
    selections = [event["iteration"] for event in json.loads((run_dir / "selections.json").read_text())]
    spans = success_spans(rows, selections)
    ends = Counter(span["end"] for span in spans)
    return {
        "run": run_dir.name,
        "config": {k: v for k, v in json.loads((run_dir / "config.json").read_text()).items() if k != "runs"},
        "summary": timeline_summary(rows),
        "spans": len(spans),
        "ends": {end: ends.get(end, 0) for end in SPAN_ENDS},
        "back_at_the_next_evaluation": sum(span["back"] for span in spans),
        "changed_route_at_the_goal": sum(len(span["routes"]) > 1 for span in spans),
        "evaluations_per_span": sorted(span["evaluations"] for span in spans),
        "span_list": spans,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="run directories with a timeline.csv")
    parser.add_argument("--out", type=Path, required=True, help="the JSON file to write")
    args = parser.parse_args()
    rows = [run_row(run) for run in args.runs]
    for row in rows:
        summary = row["summary"]
        print(
            f"{row['run']}: {summary['evaluations_with_success']} of {summary['evaluations']} evaluations with an "
            f"agent at the goal; {row['spans']} stretches at the goal, ended {row['ends']}, "
            f"{row['back_at_the_next_evaluation']} back at the next evaluation, {row['changed_route_at_the_goal']} "
            f"changed route at the goal; retention {summary['retention']}"
        )
    write_results(args.out, "route_retention", rows, rows_key="runs")


if __name__ == "__main__":
    main()
