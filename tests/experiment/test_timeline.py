"""The timeline of a run: a row per agent and evaluation, lineage through the selections, retention, resume."""

from __future__ import annotations

import contextlib
import copy
import csv
import dataclasses
import io
import json
import runpy
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_htse.experiment import PopulationReport, RecipeRun
from torchrl_htse.experiment._timeline import (
    SPAN_ENDS,
    TIMELINE,
    read_timeline,
    success_spans,
    timeline_summary,
)
from torchrl_htse.htse import HTSEConfig
from torchrl_htse.tasks import POINT

ROOT = Path(__file__).resolve().parents[2]

#: HTSE on POINT in seconds: 4 agents, selections at 2 and 4, evaluations at 2, 4, 5, a final recall at 5
TINY_HTSE = [
    "--data-frames", "1000", "--data-envs", "4", "--dataset-capacity", "500", "--embedding-steps", "2",
    "--embedding-hidden", "8", "--embedding-batch", "16", "--num-agents", "4", "--num-keep", "2",
    "--envs-per-agent", "2", "--steps-per-iteration", "40", "--selection-interval", "2", "--eval-interval", "2",
    "--checkpoint-interval", "2", "--iterations", "5", "--elitist", "--final-recall", "--final-iterations", "0",
    "--no-progress",
]  # fmt: skip
TINY_BASELINE = [
    "--num-agents", "4", "--envs-per-agent", "2", "--steps-per-iteration", "50", "--eval-interval", "2",
    "--checkpoint-interval", "2", "--iterations", "2", "--no-progress",
]  # fmt: skip


def run_in_process(script: str, *args: str) -> Path:
    """Run a recipe in this process (no second interpreter start-up); returns its run directory."""
    recipe = runpy.run_path(str(ROOT / "recipes" / script))
    with contextlib.redirect_stdout(io.StringIO()):
        summary = recipe["main"](recipe["parse_config"](recipe["Config"], list(args)))
    return Path(summary["run_dir"])


def rows_at(rows: list[dict], iteration: int, phase: str) -> list[dict]:
    return sorted(
        (r for r in rows if r["iteration"] == iteration and r["phase"] == phase), key=lambda r: r["agent"]
    )


@pytest.fixture(scope="module")
def htse_run(tmp_path_factory) -> Path:
    return run_in_process("htse_point.py", *TINY_HTSE, "--runs", str(tmp_path_factory.mktemp("htse")))


def test_an_htse_run_writes_every_evaluated_agent_with_its_phase(htse_run):
    rows = read_timeline(htse_run / TIMELINE)
    phases = {(r["iteration"], r["phase"]) for r in rows}
    assert phases == {(2, "eval"), (2, "post"), (4, "eval"), (4, "post"), (5, "eval"), (5, "recall")}
    assert len(rows) == 4 * len(phases), "one row per agent"
    with open(htse_run / "eval.csv", newline="") as f:
        evals = {int(float(r["iteration"])): r for r in csv.DictReader(f)}
    for iteration, row in evals.items():
        trained = [r["return"] for r in rows_at(rows, iteration, "eval")]
        assert trained == pytest.approx([float(row[f"eval/return_agent{i}"]) for i in range(4)])
    summary = json.loads((htse_run / "summary.json").read_text())
    recalled = rows_at(rows, 5, "recall")
    assert [r["return"] for r in recalled] == pytest.approx(summary["final_returns"]), (
        "the recall: the summary's"
    )
    assert [r["route"] for r in recalled] == summary["routes"], "the route labels the summary uses"
    assert [r["success"] for r in recalled] == summary["reached_goal"]
    for key, value in timeline_summary(rows).items():
        assert summary[key] == value, key
    assert (htse_run / "figures" / "timeline.png").stat().st_size > 0


def test_every_evaluated_agent_is_filed_by_its_descriptor_in_the_runs_archive(htse_run):
    """Each row carries the final position; the summary's run archive holds every eval and post row."""
    rows = read_timeline(htse_run / TIMELINE)
    assert all(-1.0 <= r["behaviour_0"] <= 1.0 and -1.0 <= r["behaviour_1"] <= 1.0 for r in rows), (
        "POINT's arena"
    )
    summary = json.loads((htse_run / "summary.json").read_text())
    recalled = rows_at(rows, 5, "recall")
    final_x = [p[0] for p in summary.get("final_positions", [])] or None
    assert final_x is None or [r["behaviour_0"] for r in recalled] == pytest.approx(final_x)
    archive = summary["run_archive"]
    filed = [r for r in rows if r["phase"] in ("eval", "post")]
    assert archive["agents"] == len(filed) and archive["max_return"] == pytest.approx(
        max(r["return"] for r in filed)
    )
    cells = {(int((r["behaviour_0"] + 1) / 2 * 32), int((r["behaviour_1"] + 1) / 2 * 32)) for r in filed}
    assert archive["coverage"] == pytest.approx(len(cells) / 1024, abs=2 / 1024), (
        "one cell per distinct descriptor"
    )


def test_an_htse_run_follows_each_slot_through_its_selections(htse_run):
    rows = read_timeline(htse_run / TIMELINE)
    events = json.loads((htse_run / "selections.json").read_text())
    assert [(e["iteration"], e["recall"]) for e in events] == [(2, False), (4, False), (5, True)]
    assert {r["origin"] for r in rows_at(rows, 2, "eval")} == {"initial"}
    assert [r["z"] for r in rows_at(rows, 2, "eval")] == [0, 1, 2, 3], "the initial codes"
    for event in events:
        it = event["iteration"]
        before = rows_at(rows, it, "eval")
        after = rows_at(rows, it, "recall" if event["recall"] else "post")
        seen = {
            r["z"] for r in rows if r["iteration"] < it or (r["iteration"] == it and r["phase"] == "eval")
        }
        for slot in event["kept"]:
            assert after[slot]["born"] == before[slot]["born"] and after[slot]["kept_at"] == it
            assert after[slot]["z"] == before[slot]["z"]
        for slot in event["mutated"]:
            assert (after[slot]["born"], after[slot]["origin"], after[slot]["kept_at"]) == (
                it,
                "mutated",
                None,
            )
            assert after[slot]["z"] not in seen, "a mutated slot gets a new code"
        for slot in map(int, event["restored"]):
            assert after[slot]["born"] == it
            assert after[slot]["origin"] == ("recalled" if event["recall"] else "restored")
            assert after[slot]["z"] in seen, "an agent brought back has its earlier code"


def test_show_timeline_draws_the_run_and_says_when_slots_changed(htse_run, tmp_path):
    from torchrl_htse.show import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        main([str(htse_run), "--timeline", "--out", str(tmp_path)])
    assert (tmp_path / "timeline.png").stat().st_size > 0
    lines = out.getvalue().splitlines()
    assert "successful route classes" in lines[0] and "evaluations" in lines[0]
    assert [line.split(":")[0] for line in lines[1:5]] == [f"agent {i}" for i in range(4)]
    assert "new agent (mutated)" in out.getvalue(), "the selections' mutations are changes"
    with pytest.raises(SystemExit, match=r"no timeline\.csv"):
        main([str(tmp_path), "--timeline"])


def test_a_resumed_htse_run_neither_repeats_nor_loses_rows(htse_run, tmp_path):
    run = Path(shutil.copytree(htse_run, tmp_path / htse_run.name))
    unbroken = (run / TIMELINE).read_text()
    # what a run killed right after its evaluation at 5 leaves: the checkpoint of iteration 4 and the rows of 5
    checkpoints = run / "checkpoints"
    for name in ("last.pt", "last.pt.sha256"):
        (checkpoints / name.replace("last.pt", "last.pt.prev")).replace(checkpoints / name)
    assert torch.load(checkpoints / "last.pt", weights_only=False)["iteration"] == 4
    run_in_process("htse_point.py", "--resume", str(run), "--no-progress")
    assert (run / TIMELINE).read_text() == unbroken, "iteration 5 evaluated again, its rows written once"


@pytest.mark.parametrize(("script", "env"), [("dvd_ppo.py", "point"), ("qd_ppo.py", "maze")])
def test_baselines_write_the_timeline_too(tmp_path, script, env):
    run = run_in_process(script, *TINY_BASELINE, "--env", env, "--runs", str(tmp_path))
    rows = read_timeline(run / TIMELINE)
    assert all(r["z"] is None for r in rows), "no codes"
    assert all(" | " in r["route"] for r in rows) == (env == "maze"), "MAZE's route names"
    if script == "dvd_ppo.py":  # no selection: the initial agents throughout
        assert {(r["iteration"], r["phase"], r["origin"], r["born"]) for r in rows} == {
            (2, "eval", "initial", 0)
        }
        return
    first, second = json.loads((run / "selections.json").read_text())  # QD-PPO selects every iteration
    before, after = rows_at(rows, 2, "eval"), rows_at(rows, 2, "post")
    assert [r["born"] for r in before] == [1 if s in first["mutated"] else 0 for s in range(4)]
    assert [r["born"] for r in after] == [
        2 if s in second["mutated"] else before[s]["born"] for s in range(4)
    ]


# -- the report on a hand-made population ----------------------------------------------------------------------
def point_rollout(sides: list[float], goal: list[bool]) -> TensorDict:
    """A POINT evaluation rollout ``[N, 1, 3]``: agent i passes the wall on side ``sides[i]`` (0: does not pass)."""
    n = len(sides)
    x = torch.tensor([-0.8, 0.8, 0.8]).expand(n, 3).clone()
    x[torch.tensor(sides) == 0] = -0.8
    y = torch.tensor(sides, dtype=torch.float32)[:, None].expand(n, 3)
    terminated = torch.zeros(n, 1, 3, 1, dtype=torch.bool)
    terminated[:, 0, -1, 0] = torch.tensor(goal)
    return TensorDict(
        {
            ("next", "reward"): -torch.ones(n, 1, 3, 1),
            ("next", "position"): torch.stack([x, y], -1)[:, None],
            ("next", "terminated"): terminated,
            ("collector", "mask"): torch.ones(n, 1, 3, dtype=torch.bool),
        },
        [n, 1, 3],
    )


@dataclass
class Record:
    """A selection record of the generic protocol, with the optional ``restored`` slots and ``recall`` flag."""

    iteration: int
    kept: list[int]
    mutated: list[int]
    restored: dict[int, list[int]] = field(default_factory=dict)
    recall: bool = False

    def to_dict(self) -> dict:
        return asdict(self)

    @property
    def scalars(self) -> dict[str, float]:
        return {}


class Population:
    """What the report reads of a population: ``evaluate(seed)``, ``population`` (weights) and codes."""

    def __init__(self, rollout: TensorDict) -> None:
        self.rollout = rollout
        self.population = torch.nn.Linear(2, 2)
        self.z = torch.arange(8.0).view(4, 2)

    def evaluate(self, seed: int) -> TensorDict:
        return self.rollout


def make_report(tmp_path: Path, population: Population, *, task=POINT, resume: Path | None = None):
    cfg = HTSEConfig(
        runs=tmp_path, progress=False, eval_interval=2, resume=None if resume is None else str(resume)
    )
    run = RecipeRun(cfg, "htse")
    return PopulationReport(run, task, eval_seed=1, codes=lambda: population.z), run


def select(report: PopulationReport, population: Population, record: Record, **changes) -> None:
    """What a recipe does at a selection: snapshot, the selection acting on the population (new ``rollout``,
    codes ``z``), its record."""
    before = report.snapshot(record.iteration, population)
    for name, value in changes.items():
        setattr(population, name, value)
    report.record_selection(record, [record], before)


def test_lineage_kept_slots_keep_their_birth_mutated_and_restored_ones_are_born_at_the_selection(tmp_path):
    population = Population(point_rollout([1.0, -1.0, 0.0, 0.0], [True, False, False, False]))
    report, run = make_report(tmp_path, population)
    report.evaluate(2, population)
    z = torch.tensor([[0.0, 1.0], [2.0, 3.0], [104.0, 105.0], [106.0, 107.0]])  # slots 2, 3: new codes
    moved = point_rollout([1.0, 0, -1.0, 0], [True] * 4)
    select(report, population, Record(4, kept=[0, 1], mutated=[2, 3]), rollout=moved, z=z)
    report.evaluate(4, population)
    # slot 1 mutated; the agent it held when kept at 4 comes back into slot 3, with its code
    z = torch.tensor([[0.0, 1.0], [50.0, 51.0], [104.0, 105.0], [2.0, 3.0]])
    select(report, population, Record(6, kept=[0, 2], mutated=[1], restored={3: [4, 1]}), z=z)
    report.evaluate(6, population)
    z = torch.tensor([[0.0, 1.0], [2.0, 3.0], [104.0, 105.0], [2.0, 3.0]])  # the recall: slot 3's into 1
    select(report, population, Record(8, kept=[0], mutated=[], restored={1: [6, 3]}, recall=True), z=z)
    report.evaluate(8, population)
    rows = read_timeline(run.path / TIMELINE)

    def lineage(iteration, phase):
        return [(r["born"], r["origin"], r["kept_at"], r["z"]) for r in rows_at(rows, iteration, phase)]

    initial = [(0, "initial", None, z) for z in range(4)]
    assert lineage(2, "eval") == lineage(4, "eval") == initial, "the trained population the selection saw"
    assert lineage(4, "post") == [
        (0, "initial", 4, 0),
        (0, "initial", 4, 1),
        (4, "mutated", None, 4),
        (4, "mutated", None, 5),
    ]
    assert lineage(6, "eval") == lineage(4, "post"), "no selection between: the same agents"
    assert lineage(6, "post") == [
        (0, "initial", 6, 0),
        (6, "mutated", None, 6),
        (4, "mutated", 6, 4),
        (6, "restored", None, 1),
    ]
    assert lineage(8, "recall") == [
        (0, "initial", 8, 0),
        (8, "recalled", None, 1),
        (4, "mutated", 6, 4),
        (6, "restored", None, 1),
    ], "slots neither kept nor given an agent by the recall stay as they were"
    trained = rows_at(rows, 2, "eval")
    assert [(r["route"], r["success"]) for r in trained] == [
        ("above", True),
        ("below", False),
        ("did not pass", False),
        ("did not pass", False),
    ]
    assert [r["route"] for r in rows_at(rows, 4, "post")] == [
        "above",
        "did not pass",
        "below",
        "did not pass",
    ]


def test_a_resumed_report_drops_the_rows_after_its_checkpoint_and_writes_them_once(tmp_path):
    population = Population(point_rollout([1.0, -1.0, 0.0, 0.0], [True, False, False, False]))
    unbroken, run = make_report(tmp_path / "unbroken", population)
    for iteration in (2, 4):
        unbroken.evaluate(iteration, population)
    expected = (run.path / TIMELINE).read_text()

    report, run = make_report(tmp_path / "broken", population)
    report.evaluate(2, population)
    checkpoint = copy.deepcopy(report.state_dict())  # the run's checkpoint at iteration 2
    report.evaluate(4, population)  # logged, then the process dies before its next checkpoint
    resumed, _ = make_report(tmp_path, population, resume=run.path)
    resumed.load_state_dict(checkpoint)
    resumed.evaluate(4, population)
    assert (run.path / TIMELINE).read_text() == expected

    # no checkpoint to resume from: the population stage starts again, and so do its rows
    again, _ = make_report(tmp_path, population, resume=run.path)
    again.evaluate(2, population)
    assert [r["iteration"] for r in read_timeline(run.path / TIMELINE)] == [2] * 4


def test_a_task_without_success_or_routes_writes_a_timeline_of_returns(tmp_path):
    population = Population(point_rollout([1.0, -1.0, 0.0, 0.0], [True, False, False, False]))
    task = dataclasses.replace(POINT, success=None, route_class=None, route_names=())
    report, run = make_report(tmp_path, population, task=task)
    report.evaluate(2, population)
    summary = report.finish(population)
    rows = read_timeline(run.path / TIMELINE)
    assert [(r["return"], r["success"], r["route"]) for r in rows] == [(-3.0, None, None)] * 4
    assert summary["successful_route_classes_ever"] is None and summary["retention"] is None
    assert summary["evaluations"] == 1 and summary["evaluations_with_success"] is None
    assert (run.path / "figures" / "timeline.png").stat().st_size > 0


# -- retention on a hand-made timeline ----------------------------------------------------------------------------
def row(iteration: int, agent: int, route: str | None, success: bool | None, phase: str = "eval") -> dict:
    return {"iteration": iteration, "phase": phase, "agent": agent, "route": route, "success": success}


def test_retention_counts_the_successful_route_classes_ever_found_and_still_held():
    rows = [
        row(10, 0, "a", False), row(10, 1, "b", False),
        row(20, 0, "a", True), row(20, 1, "b", False),
        row(30, 0, "a", True), row(30, 1, "b", True), row(30, 1, "c", True, phase="post"),
        row(40, 0, "a", False), row(40, 1, "b", True),
        row(50, 0, "d", False), row(50, 1, "b", True), row(50, 0, "a", True, phase="recall"),
    ]  # fmt: skip
    s = timeline_summary(rows)
    assert (s["successful_route_classes_ever"], s["successful_route_classes_final"]) == (2, 1)
    assert s["successful_routes_ever"] == ["a", "b"] and s["successful_routes_final"] == ["b"]
    assert s["retention"] == 0.5, "post and recall rows are not the trained population"
    assert (s["evaluations"], s["evaluations_with_success"]) == (5, 4)
    nothing = timeline_summary([row(10, 0, "a", False), row(20, 0, "b", False)])
    assert nothing["successful_route_classes_ever"] == 0 and nothing["retention"] is None
    no_routes = timeline_summary([row(10, 0, None, True), row(20, 0, None, False)])
    assert no_routes["successful_route_classes_ever"] is None and no_routes["evaluations_with_success"] == 1


def test_success_spans_say_what_ended_each_stretch_at_the_goal():
    def row(i, agent, success, born=0, route="above"):
        return {
            "iteration": i,
            "phase": "eval",
            "agent": agent,
            "success": success,
            "route": route,
            "born": born,
        }

    rows = [
        # slot 0: at the goal 10-20, lost in training by 30, back at 40, kept at the selection after 40, lost by 50
        row(10, 0, True), row(20, 0, True), row(30, 0, False), row(40, 0, True), row(50, 0, False),
        row(60, 0, False),
        # slot 1: at the goal at 20, replaced by the selection after 40, the new agent at the goal to the end
        row(10, 1, False), row(20, 1, True), row(30, 1, True), row(40, 1, True), row(50, 1, True, born=45),
        row(60, 1, True, born=45, route="below"),
        {**row(60, 1, False, born=60), "phase": "post"},  # not the trained population: ignored
    ]  # fmt: skip
    spans = success_spans(rows, selections=[45])
    assert [(s["agent"], s["start"], s["stop"], s["evaluations"], s["end"], s["back"]) for s in spans] == [
        (0, 10, 20, 2, "training", True),
        (0, 40, 40, 1, "kept, then lost", False),
        (1, 20, 40, 3, "replaced", False),
        (1, 50, 60, 2, "end", False),
    ]
    assert set(SPAN_ENDS) >= {s["end"] for s in spans}
    assert [s["routes"] for s in spans] == [["above"], ["above"], ["above"], ["above", "below"]], (
        "a change of route at the goal stays in the stretch, and is listed"
    )
