"""python -m torchrl_htse.show (torchrl_htse.show): the agent table, figures, videos and timeline of a run
directory or a zoo file."""

from __future__ import annotations

import csv
import dataclasses
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import imageio.v3 as iio
import numpy as np
import pytest
import torch
from helpers import corrupted_copy, eval_returns, point_evaluation

from torchrl_htse.experiment import TIMELINE, read_timeline, timeline_summary
from torchrl_htse.experiment._timeline import format_changes
from torchrl_htse.show import (
    agent_table,
    episode_video,
    format_table,
    load_curves,
    main,
    retention_line,
    show,
    show_compare,
    show_timeline,
)
from torchrl_htse.tasks import POINT
from torchrl_htse.video import RenderUnavailable, count_frames, frame_steps, tile_frames, trajectory_frames
from torchrl_htse.zoo import load_population

# -- episode videos -------------------------------------------------------------------------------------------


def _cannot_render(episode, steps, size):
    raise RenderUnavailable("no OpenGL here")


def test_episode_video_falls_back_to_an_animation_and_says_why():
    evaluation = point_evaluation()
    task = dataclasses.replace(POINT, render=_cannot_render)
    video, note = episode_video(task, evaluation, [0, 1], max_frames=4, size=32)
    assert video.shape == (4, 32, 2 * 32 + 2, 3) and "no OpenGL here" in note
    expected = trajectory_frames(
        POINT.draw, evaluation.positions, evaluation.lengths, frame_steps(9, 4), size=32
    )
    assert np.array_equal(video[:, 16:], tile_frames(expected)[:, 16:]), "the animation, labels aside"


def test_episode_video_refuses_agents_it_does_not_have():
    with pytest.raises(ValueError, match=r"agents must be in \[0, 2\)"):
        episode_video(POINT, point_evaluation(), [0, 5])
    with pytest.raises(ValueError, match="at least one"):
        episode_video(POINT, point_evaluation(), [])


def test_show_refuses_bad_settings_before_doing_anything(tmp_path):
    with pytest.raises(ValueError, match="size must be an int >= 16"):
        show(tmp_path, size=4)
    with pytest.raises(ValueError, match="max_frames must be an int >= 2"):
        show(tmp_path, max_frames=1)
    with pytest.raises(ValueError, match="video_format"):
        show(tmp_path, video_format="avi")
    with pytest.raises(ValueError, match="neither a run directory"):
        show(tmp_path)


# -- a run directory and a zoo file ----------------------------------------------------------------------------
def test_show_of_a_run_writes_its_figures_and_a_table_row_per_agent(dvd_run, capsys):
    shown = show(dvd_run)
    out = dvd_run / "show"
    assert sorted(p.name for p in shown.files) == ["agents.csv", "best_trajectories.png", "reward_curves.png"]
    assert all(p.parent == out and p.read_bytes()[:4] in (b"\x89PNG", b"agen") for p in shown.files)
    zoo = load_population(dvd_run / "zoo.pt")
    assert [row["agent"] for row in shown.table] == [0, 1, 2]
    for row, agent in zip(shown.table, zoo.agents, strict=True):
        assert row["return"] == round(agent.return_, 3) and row["replayed"] == row["return"], (
            "replayed as recorded"
        )
        assert (row["success"], row["route"]) == (agent.success, agent.route)
        assert row["nearest"] in {0, 1, 2} - {row["agent"]} and row["trajectory_distance"] > 0
    with open(out / "agents.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == [
        "agent",
        "return",
        "replayed",
        "success",
        "route",
        "nearest",
        "trajectory_distance",
    ]
    assert [float(r["return"]) for r in rows] == [row["return"] for row in shown.table]
    printed = capsys.readouterr().out
    assert printed.startswith(f"{dvd_run / 'zoo.pt'}: 3 agents of point at iteration 2\n")
    assert format_table(shown.table) in printed and "replay to other returns" not in printed
    assert all(f"wrote {p}" in printed for p in shown.files)


def test_show_video_holds_every_chosen_agents_episode_in_the_frames_asked_for(dvd_run):
    shown = show(dvd_run, video=True, agents=[2, 0], max_frames=6, size=32, quiet=True)
    video = dvd_run / "show" / "video.gif"
    assert video in shown.files
    longest = max(int(shown.evaluation.lengths[i]) for i in (2, 0))
    assert count_frames(video) == len(frame_steps(longest, 6))
    frame = next(iio.imiter(video))
    assert frame.shape[:2] == (32, 2 * 32 + 2), "two panels of 32 pixels side by side"
    assert shown.video_note == "rendered by the task" or shown.video_note.startswith("animation")


def test_show_of_an_earlier_evaluation_replays_the_agents_kept_then(dvd_run):
    shown = show(dvd_run, iteration=1, quiet=True)
    assert shown.zoo.iteration == 1 and (dvd_run / "zoo-1.pt").exists()
    expected = eval_returns(dvd_run, 1)
    assert [row["return"] for row in shown.table] == pytest.approx([round(r, 3) for r in expected])
    with pytest.raises(SystemExit, match=r"iteration must be one of .*\[1, 2\]"):
        main([str(dvd_run), "--iteration", "3"])
    with pytest.raises(ValueError, match="a zoo file holds one population"):
        show(dvd_run / "zoo.pt", iteration=1)


def test_show_of_a_zoo_file_writes_beside_it(tiny_dvd_run, tmp_path):
    zoo = Path(shutil.copy(tiny_dvd_run / "zoo.pt", tmp_path / "best.pt"))
    shown = show(zoo, quiet=True)
    assert {p.relative_to(tmp_path).as_posix() for p in shown.files} == {
        "best-show/agents.csv",
        "best-show/best_trajectories.png",
    }, "without its run directory there are no reward curves"


def test_show_of_a_corrupted_zoo_exits_non_zero_naming_the_file(tiny_dvd_run, tmp_path):
    bad = corrupted_copy(tiny_dvd_run / "zoo.pt", tmp_path / "zoo.pt")
    with pytest.raises(SystemExit, match=r"^error: .*zoo\.pt does not match the SHA-256 it carries") as exit_:
        main([str(bad)])
    assert exit_.value.code != 0 and not (tmp_path / "zoo-show").exists()


def test_show_refuses_agents_without_a_video_and_an_out_that_is_a_file(tiny_dvd_run, tmp_path):
    with pytest.raises(SystemExit, match=r"^error: agents chooses the agents of the video: .*--video"):
        main([str(tiny_dvd_run / "zoo.pt"), "--agents", "1"])  # it was ignored without a word
    file = tmp_path / "figures"
    file.write_text("")
    with pytest.raises(SystemExit, match=r"^error: out must be a folder to write into; .*figures is a file"):
        main([str(tiny_dvd_run / "zoo.pt"), "--out", str(file)])


def test_show_compare_draws_two_runs_in_one_figure_and_prints_both_tables(dvd_run, tiny_dvd_run, capsys):
    path = show_compare(dvd_run, tiny_dvd_run)
    assert path == dvd_run.parent / f"compare-{dvd_run.name}-{tiny_dvd_run.name}" / "compare.png"
    assert path.read_bytes()[:4] == b"\x89PNG"
    printed = capsys.readouterr().out
    assert (
        f"{dvd_run}:\n" in printed and f"{tiny_dvd_run}:\n" in printed and printed.endswith(f"wrote {path}\n")
    )
    with pytest.raises(ValueError, match="--compare takes two run directories"):
        show_compare(dvd_run, dvd_run.parent)


def test_the_command_line_wants_a_source_or_two_runs(capsys):
    with pytest.raises(SystemExit):
        main([])
    assert "give either SOURCE or --compare RUN_A RUN_B" in capsys.readouterr().err


# -- the table, the curves, the timeline -----------------------------------------------------------------------
def _zoo(embeddings: list) -> SimpleNamespace:
    agents = [
        SimpleNamespace(index=i, return_=-1.0 - i, success=i == 0, route="above", embedding=e)
        for i, e in enumerate(embeddings)
    ]
    return SimpleNamespace(agents=agents)


def test_agent_table_finds_the_nearest_agent_by_embedding_where_recorded_else_by_trajectory():
    positions = torch.tensor([0.0, 1.0, 5.0]).view(3, 1, 1).expand(3, 4, 2)  # at (v, v) for 4 steps
    evaluation = SimpleNamespace(returns=torch.tensor([-1.0, -2.5, -3.0]), positions=positions)
    rows = agent_table(_zoo([None, None, None]), evaluation)
    assert [row["nearest"] for row in rows] == [1, 0, 1]
    expected = [4 * 2**0.5, 4 * 2**0.5, 16 * 2**0.5]  # 4 steps at sqrt(2) * |v_i - v_j|, to 4 decimals
    assert [row["trajectory_distance"] for row in rows] == pytest.approx(expected, abs=1e-4)
    assert [row["replayed"] for row in rows] == [-1.0, -2.5, -3.0] and rows[0]["success"] is True

    rows = agent_table(_zoo([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]), evaluation)  # cosine distance
    assert [row["nearest"] for row in rows] == [1, 0, 1] and "trajectory_distance" not in rows[0]
    assert [row["embedding_distance"] for row in rows] == pytest.approx([1 - 0.5**0.5] * 3, abs=1e-4)

    (row,) = agent_table(
        _zoo([None]), SimpleNamespace(returns=evaluation.returns[:1], positions=positions[:1])
    )
    assert row["nearest"] is None and row["trajectory_distance"] is None, "no other agent"


def test_format_table_aligns_the_columns_and_writes_missing_values_as_a_dash():
    text = format_table([{"agent": 0, "route": None}, {"agent": 12, "route": "above"}])
    assert text.splitlines() == ["agent  route", "    0      -", "   12  above"]
    assert format_table([]) == "(no agents)"


def test_load_curves_reads_every_agents_returns_and_the_mutations(dvd_run):
    iterations, returns, mutations = load_curves(dvd_run)
    assert iterations.tolist() == [1, 2] and returns.shape == (2, 3) and mutations == []
    for row, iteration in zip(returns.tolist(), (1, 2), strict=True):
        assert row == pytest.approx(eval_returns(dvd_run, iteration))
    (dvd_run / "selections.json").write_text(json.dumps([{"iteration": 2, "mutated": [0, 2]}]))
    assert load_curves(dvd_run)[2] == [(2, [0, 2])]
    (dvd_run / "eval.csv").unlink()
    assert load_curves(dvd_run) is None


def test_retention_line_says_only_what_the_task_measures():
    summary = {
        "successful_route_classes_ever": 2, "successful_route_classes_final": 2, "retention": None,
        "evaluations": 4, "evaluations_with_success": 0,
    }  # fmt: skip
    assert retention_line(summary) == (
        "successful route classes: 2 ever, 2 at the end; an agent at the goal at 0 of 4 evaluations"
    )
    bare = {**summary, "successful_route_classes_ever": None, "evaluations_with_success": None}
    assert retention_line(bare) == "4 evaluations (the task has no success test)"


def test_show_timeline_draws_the_runs_timeline_and_prints_what_changed(dvd_run, capsys):
    path = show_timeline(dvd_run)
    assert path == dvd_run / "show" / "timeline.png" and path.read_bytes()[:4] == b"\x89PNG"
    rows = read_timeline(dvd_run / TIMELINE)
    assert len(rows) == 2 * 3, "each agent at each evaluation"
    printed = capsys.readouterr().out
    assert printed.startswith(f"{dvd_run}: {retention_line(timeline_summary(rows))}\n")
    assert format_changes(rows) in printed and printed.endswith(f"wrote {path}\n")
    header = (dvd_run / TIMELINE).read_text().splitlines()[0]
    (dvd_run / TIMELINE).write_text(header + "\n")
    with pytest.raises(ValueError, match="holds no rows yet"):
        show_timeline(dvd_run)
    (dvd_run / TIMELINE).unlink()
    with pytest.raises(SystemExit, match=r"has no timeline\.csv"):
        main([str(dvd_run), "--timeline"])
