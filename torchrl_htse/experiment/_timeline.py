"""The timeline of a run: every evaluated agent at every evaluation, with where it came from.

``timeline.csv`` holds one row per agent and evaluation (:data:`TIMELINE_COLUMNS`): its return, success and
route class (the task's route or style label, as ``summary.json`` names them) and its lineage, which
:class:`Lineage` follows through the generic :class:`~torchrl_htse.experiment.SelectionRecord` (``kept``,
``mutated``, and where a record has them, ``restored`` slots and a ``recall`` flag). :func:`timeline_summary`
counts what the trained population found and kept: successful route classes ever and at the end.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import torch

from ._evaluation import Evaluation
from ._rundir import truncate_rows
from ._selection import SelectionRecord

#: The file in the run directory.
TIMELINE = "timeline.csv"

#: Its columns: ``born`` is the iteration of the selection that put the slot's agent there (0: the initial
#: agent), ``origin`` how it came (``initial``, ``mutated``, ``restored``: an earlier kept agent brought back,
#: ``recalled``: the same at a final recall), ``kept_at`` the last selection that kept it since, ``z`` the id
#: of its code (codes numbered in the order they first appear; empty without codes), ``behaviour_0`` and
#: ``behaviour_1`` the first two dimensions of the behaviour at the episode's last step: the descriptor the
#: grid archive files the agent under (:func:`timeline_archive_scores`).
TIMELINE_COLUMNS = (
    "iteration",
    "phase",
    "agent",
    "return",
    "success",
    "route",
    "born",
    "origin",
    "kept_at",
    "z",
    "behaviour_0",
    "behaviour_1",
)
#: Cells along each dimension of the grid archive of every agent a run evaluated (:func:`timeline_archive_scores`):
#: 32 x 32 = 1,024, the size of QDax's archives and of MAP-Elites' (``recipes/map_elites.py``).
RUN_ARCHIVE_CELLS = (32, 32)

#: ``eval``: the trained population (before a selection where one follows); ``post``: after a selection;
#: ``recall``: after a final recall.
PHASES = ("eval", "post", "recall")


@dataclass(frozen=True)
class SlotLineage:
    """Where one slot's current agent comes from."""

    born: int = 0  #: iteration of the selection that put it there (0: the initial agent)
    origin: str = "initial"  #: ``initial``, ``mutated``, ``restored`` or ``recalled``
    kept_at: int | None = None  #: the last selection that kept it, None if none has since it came


class Lineage:
    """Every slot's :class:`SlotLineage`, carried through the selections of a run.

    Examples:
        >>> from types import SimpleNamespace
        >>> lineage = Lineage()
        >>> lineage.apply(SimpleNamespace(iteration=50, kept=[0], mutated=[1]))
        >>> [lineage[slot] for slot in (0, 1)]  # doctest: +NORMALIZE_WHITESPACE
        [SlotLineage(born=0, origin='initial', kept_at=50),
         SlotLineage(born=50, origin='mutated', kept_at=None)]
    """

    def __init__(self, slots: dict[int, SlotLineage] | None = None) -> None:
        self.slots: dict[int, SlotLineage] = dict(slots or {})

    def __getitem__(self, slot: int) -> SlotLineage:
        return self.slots.get(slot, SlotLineage())

    def copy(self) -> Lineage:
        return Lineage(self.slots)

    def apply(self, record: SelectionRecord) -> None:
        """Follow one selection: kept slots keep their agent (``kept_at`` set), mutated slots get a new one; slots a
        record lists in ``restored`` (a mapping or list of slots) receive an earlier agent, ``recalled`` where
        the record says ``recall``. Other slots keep their agent untouched."""
        iteration = int(record.iteration)
        brought_back = "recalled" if getattr(record, "recall", False) else "restored"
        for slot in (int(s) for s in getattr(record, "restored", None) or ()):
            self.slots[slot] = SlotLineage(born=iteration, origin=brought_back)
        for slot in record.kept:
            self.slots[int(slot)] = replace(self[int(slot)], kept_at=iteration)
        for slot in record.mutated:
            self.slots[int(slot)] = SlotLineage(born=iteration, origin="mutated")

    def state_dict(self) -> dict[int, dict[str, Any]]:
        return {slot: asdict(entry) for slot, entry in self.slots.items()}

    @classmethod
    def from_state(cls, state: dict[int, dict[str, Any]]) -> Lineage:
        return cls({int(slot): SlotLineage(**entry) for slot, entry in state.items()})


class CodeBook:
    """Numbers codes (HTSE's ``z``) in the order they first appear, so a code that comes back keeps its id.

    Examples:
        >>> book = CodeBook()
        >>> book.ids(torch.tensor([[0.0, 1.0], [2.0, 3.0]])), book.ids(torch.tensor([[4.0, 5.0], [0.0, 1.0]]))
        ([0, 1], [2, 0])
    """

    def __init__(self, codes: torch.Tensor | None = None) -> None:
        self.codes = codes  #: ``[M, d]``, every code seen, by id

    def ids(self, codes: torch.Tensor) -> list[int]:
        """The id of each row of ``codes`` ``[N, d]``, registering the new ones."""
        out = []
        for code in codes.detach().cpu().float():
            if self.codes is None:
                self.codes = code[None].clone()
            match = (self.codes == code).all(-1).nonzero()
            if match.numel() == 0:
                self.codes = torch.cat([self.codes, code[None]])
                match = torch.tensor([[len(self.codes) - 1]])
            out.append(int(match[0, 0]))
        return out


def timeline_rows(
    iteration: int,
    phase: str,
    evaluation: Evaluation,
    lineage: Lineage,
    z_ids: Sequence[int] | None = None,
) -> list[dict[str, Any]]:
    """One row per agent of ``evaluation`` (the columns of :data:`TIMELINE_COLUMNS`); success and route are
    None where the task has none.

    Examples:
        >>> from types import SimpleNamespace
        >>> ev = SimpleNamespace(returns=torch.tensor([-1.0, -2.0]), reached_goal=torch.tensor([True, False]),
        ...     route_name_of=lambda i: ["above", "below"][i])
        >>> rows = timeline_rows(10, "eval", ev, Lineage(), z_ids=[0, 1])
        >>> [(r["agent"], r["success"], r["route"], r["origin"], r["z"]) for r in rows]
        [(0, True, 'above', 'initial', 0), (1, False, 'below', 'initial', 1)]
    """
    if phase not in PHASES:
        raise ValueError(f"phase must be one of {PHASES}, got {phase!r}")
    rows = []
    final = _final_behaviour(evaluation)
    for agent, ret in enumerate(evaluation.returns.tolist()):
        entry = lineage[agent]
        success = None if evaluation.reached_goal is None else bool(evaluation.reached_goal[agent])
        rows.append(
            {
                "iteration": int(iteration),
                "phase": phase,
                "agent": agent,
                "return": float(ret),
                "success": success,
                "route": evaluation.route_name_of(agent),
                "born": entry.born,
                "origin": entry.origin,
                "kept_at": entry.kept_at,
                "z": None if z_ids is None else int(z_ids[agent]),
                **{
                    f"behaviour_{d}": None
                    if final is None or d >= final.shape[-1]
                    else float(final[agent, d])
                    for d in range(2)
                },
            }
        )
    return rows


def _final_behaviour(evaluation: Evaluation) -> torch.Tensor | None:
    positions, lengths = getattr(evaluation, "positions", None), getattr(evaluation, "lengths", None)
    if positions is None or lengths is None:
        return None
    return positions[torch.arange(len(lengths)), lengths - 1]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(int(value))
    return str(value)


def append_rows(path: str | Path, rows: Iterable[dict[str, Any]]) -> None:
    """Append ``rows`` to the timeline at ``path`` in one write (the header first, for a new file).

    Examples:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / TIMELINE
        >>> append_rows(p, [{"iteration": 2, "phase": "eval", "agent": 0, "return": -1.5, "success": None}])
        >>> p.read_text().splitlines()
        ['iteration,phase,agent,return,success,route,born,origin,kept_at,z,behaviour_0,behaviour_1', '2,eval,0,-1.5,,,,,,,,']
    """
    path = Path(path)
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    if not path.exists():
        writer.writerow(TIMELINE_COLUMNS)
    writer.writerows([_cell(row.get(c)) for c in TIMELINE_COLUMNS] for row in rows)
    with open(path, "a", newline="") as f:
        f.write(buffer.getvalue())
        f.flush()


def drop_rows_after(path: str | Path, iteration: int) -> int:
    """Drop the rows logged after ``iteration`` (a resumed run evaluates those again); returns how many."""
    return truncate_rows(path, "iteration", iteration)


def _optional(text: str, kind: type) -> Any:
    if text == "":
        return None
    if kind is bool:
        return text not in ("0", "False")
    return kind(float(text)) if kind is int else kind(text)


def read_timeline(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a ``timeline.csv``, typed (ints, floats, bools; None for an empty cell).

    Examples:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / TIMELINE
        >>> append_rows(p, [{"iteration": 2, "phase": "eval", "agent": 0, "return": -1.5, "success": True,
        ...     "route": "above", "born": 0, "origin": "initial"}])
        >>> row = read_timeline(p)[0]
        >>> row["iteration"], row["success"], row["route"], row["kept_at"]
        (2, True, 'above', None)
    """
    kinds = {
        "iteration": int,
        "agent": int,
        "return": float,
        "success": bool,
        "born": int,
        "kept_at": int,
        "z": int,
        "behaviour_0": float,
        "behaviour_1": float,
    }
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return [{c: _optional(row.get(c) or "", kinds.get(c, str)) for c in TIMELINE_COLUMNS} for row in rows]


def successful_routes(rows: Iterable[dict[str, Any]]) -> set[str]:
    """The route classes of the successful agents among ``rows``."""
    return {r["route"] for r in rows if r["success"] and r["route"] is not None}


def timeline_summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """What the trained population (``eval`` rows; no ``post`` or ``recall``) found and kept.

    * ``successful_route_classes_ever``: route classes reached by a successful agent at any evaluation (the
      union over the evaluations), ``successful_route_classes_final``: at the last one, ``retention``:
      final / ever (None where ever is 0), and the names of both sets (``successful_routes_*``);
    * ``evaluations``, and ``evaluations_with_success``: those with an agent at the goal.

    What the task lacks is None: route counts without route classes or success, the success count
    without success.

    Examples:
        >>> rows = [{"iteration": i, "phase": "eval", "success": s, "route": r}
        ...         for i, s, r in [(10, True, "a"), (10, False, "b"), (20, True, "b"), (30, True, "b")]]
        >>> rows.append({"iteration": 30, "phase": "recall", "success": True, "route": "a"})  # not trained
        >>> s = timeline_summary(rows)
        >>> s["successful_route_classes_ever"], s["successful_route_classes_final"], s["retention"]
        (2, 1, 0.5)
        >>> s["evaluations"], s["evaluations_with_success"]
        (3, 3)
    """
    trained = [r for r in rows if r["phase"] == "eval"]
    iterations = sorted({r["iteration"] for r in trained})
    has_success = any(r["success"] is not None for r in trained)
    has_routes = has_success and any(r["route"] is not None for r in trained)
    ever = successful_routes(trained)
    final = successful_routes(r for r in trained if iterations and r["iteration"] == iterations[-1])
    with_success = {r["iteration"] for r in trained if r["success"]}
    return {
        "successful_route_classes_ever": len(ever) if has_routes else None,
        "successful_route_classes_final": len(final) if has_routes else None,
        "retention": len(final) / len(ever) if has_routes and ever else None,
        "successful_routes_ever": sorted(ever) if has_routes else None,
        "successful_routes_final": sorted(final) if has_routes else None,
        "evaluations": len(iterations),
        "evaluations_with_success": len(with_success) if has_success else None,
    }


def archived_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The timeline rows that go into a run's archive (:func:`timeline_archive_scores`): every ``eval`` and
    ``post`` row with a descriptor (``behaviour_0``, ``behaviour_1``).

    Examples:
        >>> rows = [{"phase": "eval", "behaviour_0": 0.1, "behaviour_1": 0.2}, {"phase": "recall", "behaviour_0": 0.1,
        ...          "behaviour_1": 0.2}, {"phase": "post", "behaviour_0": None, "behaviour_1": None}]
        >>> len(archived_rows(rows))
        1
    """
    return [
        r
        for r in rows
        if r.get("phase") in ("eval", "post")
        and r.get("behaviour_0") is not None
        and r.get("behaviour_1") is not None
    ]


def timeline_archive_scores(
    rows: Sequence[dict[str, Any]],
    arena: Sequence[float],
    *,
    offset: float,
    cells: tuple[int, int] = RUN_ARCHIVE_CELLS,
) -> dict[str, float] | None:
    """Coverage, QD-score and best return of the elitist grid archive of every agent a run evaluated.

    The QD field's way to score a population method beside MAP-Elites (a "passive archive"): every ``eval`` and
    ``post`` row with a descriptor (``behaviour_0``, ``behaviour_1``) goes into the cell of its descriptor on a
    ``cells`` grid over ``arena``, each cell keeping its best return (:func:`~torchrl_htse.metrics.grid_archive_scores`,
    ``offset`` the task's QD-score offset). None when no row has a descriptor (a timeline written before them).

    Examples:
        >>> rows = [{"phase": "eval", "return": r, "behaviour_0": x, "behaviour_1": 0.5} for r, x in
        ...         [(-1.0, 0.1), (-3.0, 0.12), (-2.0, 0.9)]]
        >>> s = timeline_archive_scores(rows, (0, 1, 0, 1), offset=-10.0, cells=(2, 2))
        >>> s["coverage"], s["qd_score"], s["max_return"], s["agents"]
        (0.5, 17.0, -1.0, 3)
    """
    from torchrl_htse.metrics import grid_archive_scores

    filed = archived_rows(rows)
    if not filed:
        return None
    final = torch.tensor([[r["behaviour_0"], r["behaviour_1"]] for r in filed], dtype=torch.float64)
    returns = torch.tensor([r["return"] for r in filed], dtype=torch.float64)
    scores = grid_archive_scores(final, returns, arena, cells=cells, offset=offset)
    return {**scores, "max_return": float(returns.max()), "agents": len(filed)}


def _state(row: dict[str, Any]) -> tuple[Any, ...]:
    return row["route"], row["success"], row["born"]


def slot_changes(rows: Sequence[dict[str, Any]]) -> dict[int, list[dict[str, Any]]]:
    """Per agent slot, the rows where its route, success or agent (``born``) changed, the first row included.

    Examples:
        >>> rows = [{"iteration": i, "phase": "eval", "agent": 0, "success": s, "route": "a", "born": b}
        ...         for i, s, b in [(10, False, 0), (20, True, 0), (30, True, 0), (40, True, 40)]]
        >>> [r["iteration"] for r in slot_changes(rows)[0]]
        [10, 20, 40]
    """
    changes: dict[int, list[dict[str, Any]]] = {}
    for row in rows:
        seen = changes.setdefault(row["agent"], [])
        if not seen or _state(seen[-1]) != _state(row):
            seen.append(row)
    return dict(sorted(changes.items()))


def format_changes(rows: Sequence[dict[str, Any]]) -> str:
    """:func:`slot_changes` as text, a line per slot: ``iteration phase: route (goal), new agent (origin)``.

    Examples:
        >>> rows = [{"iteration": i, "phase": p, "agent": 0, "success": s, "route": "a", "born": b,
        ...          "origin": o} for i, p, s, b, o in [(10, "eval", False, 0, "initial"),
        ...                                              (20, "eval", True, 0, "initial"),
        ...                                              (20, "post", False, 20, "mutated")]]
        >>> print(format_changes(rows))
        agent 0: 10 eval a; 20 eval a (goal); 20 post a, new agent (mutated)
    """
    lines = []
    for agent, changed in slot_changes(rows).items():
        parts, born = [], None
        for row in changed:
            text = f"{row['iteration']} {row['phase']} {row['route'] if row['route'] is not None else '-'}"
            text += " (goal)" if row["success"] else ""
            if born is not None and row["born"] != born:
                text += f", new agent ({row['origin']})"
            born = row["born"]
            parts.append(text)
        lines.append(f"agent {agent}: " + "; ".join(parts))
    return "\n".join(lines)


#: How a stretch of evaluations at the goal ended (:func:`success_spans`): ``training``: the same agent, with
#: no selection in between, no longer at the goal; ``kept, then lost``: a selection kept it, the training
#: after lost it before the next evaluation; ``replaced``: a selection put another agent in its slot;
#: ``end``: the run ended with it at the goal.
SPAN_ENDS = ("training", "kept, then lost", "replaced", "end")


def success_spans(rows: Sequence[dict[str, Any]], selections: Sequence[int] = ()) -> list[dict[str, Any]]:
    """Every stretch of consecutive evaluations (``eval`` rows) in which one agent of a slot was at the goal.

    Each span has its ``agent`` slot, ``start`` and ``stop`` iteration, ``evaluations`` (how many), its
    ``route`` (its first evaluation's) and ``routes`` (every route it took, in order, a change of route while
    at the goal being a new entry: ``["wait", "cruise"]``), how it ended (``end``: one of :data:`SPAN_ENDS`,
    ``selections`` being the iterations selections followed) and ``back``: whether that agent was at the goal again at the evaluation after the loss (a
    route training lost and found again, not evaluation noise: evaluations are deterministic).

    Examples:
        >>> def row(i, agent, success, born=0):
        ...     return {"iteration": i, "phase": "eval", "agent": agent, "success": success, "route": "a",
        ...             "born": born}
        >>> rows = [row(10, 0, True), row(20, 0, False), row(30, 0, True), row(40, 0, True, born=35)]
        >>> [(s["start"], s["stop"], s["end"], s["back"]) for s in success_spans(rows, selections=[35])]
        [(10, 10, 'training', True), (30, 30, 'replaced', False), (40, 40, 'end', False)]
    """
    trained = {(r["iteration"], r["agent"]): r for r in rows if r["phase"] == "eval"}
    iterations = sorted({i for i, _ in trained})
    spans = []
    for agent in sorted({a for _, a in trained}):
        column = [trained.get((i, agent)) for i in iterations]
        k = 0
        while k < len(column):
            first = column[k]
            if first is None or not first["success"]:
                k += 1
                continue
            start = k
            while k + 1 < len(column) and _same_agent_at_goal(first, column[k + 1]):
                k += 1
            spans.append(_span(agent, column, iterations, start, k, selections))
            k += 1
    return spans


def _same_agent_at_goal(first: dict[str, Any], row: dict[str, Any] | None) -> bool:
    return row is not None and bool(row["success"]) and row["born"] == first["born"]


def _span(
    agent: int,
    column: list[dict[str, Any] | None],
    iterations: list[int],
    start: int,
    stop: int,
    selections: Sequence[int],
) -> dict[str, Any]:
    first, after = column[start], column[stop + 1] if stop + 1 < len(column) else None
    if after is None:
        end = "end"
    elif after["born"] != first["born"]:
        end = "replaced"
    elif any(iterations[stop] <= s < iterations[stop + 1] for s in selections):
        end = "kept, then lost"
    else:
        end = "training"
    again = column[stop + 2] if stop + 2 < len(column) else None
    back = end in ("training", "kept, then lost") and _same_agent_at_goal(first, again)
    return {
        "agent": agent,
        "start": iterations[start],
        "stop": iterations[stop],
        "evaluations": stop - start + 1,
        "route": first["route"],
        "routes": _route_changes([r["route"] for r in column[start : stop + 1]]),
        "end": end,
        "back": back,
    }


def _route_changes(routes: list[Any]) -> list[Any]:
    """The routes in order, each run of the same route once: ``[a, a, b, a] -> [a, b, a]``."""
    return [route for k, route in enumerate(routes) if k == 0 or route != routes[k - 1]]
