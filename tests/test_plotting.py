"""The figures (torchrl_htse.plotting): what each draws on small inputs, and save_figure."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
import torch
from matplotlib.collections import QuadMesh
from matplotlib.patches import Circle

from torchrl_htse.envs import MAZE_LAYOUT, POINT_LAYOUT
from torchrl_htse.plotting import (
    as_plane,
    draw_background,
    draw_layout,
    plot_best_trajectories,
    plot_population_snapshots,
    plot_reward_curves,
    plot_timeline,
    plot_trajectories,
    save_figure,
)


def test_trajectory_figure_is_written(tmp_path):
    fig = plot_trajectories(MAZE_LAYOUT, torch.rand(4, 20, 2) * 2, labels=list("abcd"), title="t")
    out = save_figure(fig, tmp_path / "fig.png")
    assert out.stat().st_size > 1000 and out.read_bytes()[:4] == b"\x89PNG"


def test_trajectory_figure_refuses_bad_shapes():
    with pytest.raises(ValueError, match="positions"):
        plot_trajectories(MAZE_LAYOUT, torch.rand(4, 20, 3))
    with pytest.raises(ValueError, match="labels"):
        plot_trajectories(MAZE_LAYOUT, torch.rand(4, 20, 2), labels=["a"])


def test_best_trajectories_draws_the_k_best(tmp_path):
    returns = torch.tensor([-5.0, -1.0, -3.0, -2.0])
    fig = plot_best_trajectories(
        MAZE_LAYOUT, torch.rand(4, 10, 2), returns, k=2, lengths=torch.tensor([10, 4, 10, 6])
    )
    lines = fig.axes[0].lines
    assert [line.get_label() for line in lines] == ["agent 1 (-1.0)", "agent 3 (-2.0)"]
    assert [len(line.get_xdata()) for line in lines] == [4, 6]
    save_figure(fig, tmp_path / "best.png")


def test_reward_curves_mark_mutations():
    fig = plot_reward_curves(
        torch.arange(0, 100, 10), -torch.rand(10, 4) * 100, mutations=[(50, [1, 3])], signed_log_scale=True
    )
    ax = fig.axes[0]
    assert len(ax.lines) == 1 + 4 + 1, "the median, every agent, the selection"
    crosses = [
        c for c in ax.collections if len(c.get_offsets()) and c.get_offsets().shape[-1] == 2 and c.get_paths()
    ]
    marked = [c for c in crosses if c.get_offsets()[:, 0].tolist() == [50.0, 50.0]]
    assert len(marked) == 1, "a cross on each mutated agent's curve at the selection"
    median = ax.lines[0].get_ydata()  # the median of the agents at each evaluation
    agents = torch.tensor(np.array([line.get_ydata() for line in ax.lines[1:5]]))
    assert torch.allclose(
        torch.as_tensor(median, dtype=torch.float32), agents.quantile(0.5, dim=0).float(), atol=1e-5
    )
    with pytest.raises(ValueError, match="returns"):
        plot_reward_curves(torch.arange(3), torch.rand(4, 2))


def test_save_figure_writes_a_png_atomically_and_closes_the_figure(tmp_path, monkeypatch):
    fig, _ = plt.subplots()
    path = save_figure(fig, tmp_path / "new" / "folder" / "fig.png")
    assert path.read_bytes()[:4] == b"\x89PNG" and [p.name for p in path.parent.iterdir()] == ["fig.png"]
    assert not plt.fignum_exists(fig.number), "closed once written"

    def broken_savefig(*args, **kwargs):
        raise OSError("disk full")

    again, _ = plt.subplots()
    monkeypatch.setattr(again, "savefig", broken_savefig)
    before = path.read_bytes()
    with pytest.raises(OSError, match="disk full"):
        save_figure(again, path)
    assert path.read_bytes() == before, "a failed write leaves the old figure"
    plt.close(again)


def test_draw_layout_draws_the_arena_walls_start_region_and_goal():
    fig, ax = plt.subplots()
    assert draw_layout(ax, MAZE_LAYOUT) is ax
    patches = ax.patches
    assert len(patches) == 1 + len(MAZE_LAYOUT.walls) + 2, "arena, walls, start region, goal"
    goal = patches[-1]
    assert isinstance(goal, Circle) and goal.center == tuple(MAZE_LAYOUT.goal)
    assert goal.radius == MAZE_LAYOUT.goal_radius
    x0, x1, y0, y1 = MAZE_LAYOUT.arena
    assert ax.get_xlim()[0] < x0 < x1 < ax.get_xlim()[1] and ax.get_ylim()[0] < y0 < y1 < ax.get_ylim()[1]
    assert ax.get_aspect() == 1.0
    plt.close(fig)


def test_draw_background_takes_a_layout_a_tasks_draw_or_nothing():
    fig, axes = plt.subplots(1, 3)
    draw_background(axes[0], POINT_LAYOUT)
    assert len(axes[0].patches) == 1 + len(POINT_LAYOUT.walls) + 2
    calls = []
    draw_background(axes[1], calls.append)
    assert calls == [axes[1]], "a task's draw(ax) is called with the axes"
    draw_background(axes[2], None)
    assert axes[2].get_aspect() == 1.0 and not axes[2].patches
    plt.close(fig)


def test_as_plane_takes_the_first_two_entries_or_step_and_value():
    positions = torch.arange(24.0).reshape(2, 3, 4)
    assert torch.equal(as_plane(positions), positions[..., :2])
    one = as_plane(torch.tensor([[[5.0], [6.0], [7.0]]]))
    assert one.tolist() == [[[0.0, 5.0], [1.0, 6.0], [2.0, 7.0]]]
    with pytest.raises(ValueError, match=r"\[N, T, D\]"):
        as_plane(torch.zeros(3, 2))


def test_best_trajectories_of_one_dimensional_behaviours_are_drawn_over_the_steps():
    positions = torch.tensor([[[1.0], [2.0], [3.0]], [[0.0], [0.0], [0.0]], [[4.0], [5.0], [9.0]]])
    fig = plot_best_trajectories(
        None, positions, torch.tensor([0.0, -1.0, 2.0]), k=2, lengths=torch.tensor([3, 3, 2])
    )
    ax = fig.axes[0]
    assert [line.get_label() for line in ax.lines] == ["agent 2 (2.0)", "agent 0 (0.0)"]
    assert ax.lines[0].get_xydata().tolist() == [[0.0, 4.0], [1.0, 5.0]], "step, value; cut at the length"
    assert ax.get_title() == "best 2 agents"
    with pytest.raises(ValueError, match="returns"):
        plot_best_trajectories(None, positions, torch.zeros(2))
    plt.close(fig)


def test_reward_curves_of_two_runs_share_one_axes():
    fig, ax = plt.subplots()
    plot_reward_curves(
        torch.arange(3), -torch.rand(3, 4), ax=ax, label="run a", color="C0", agent_lines=False
    )
    plot_reward_curves(
        torch.arange(3), -torch.rand(3, 2), ax=ax, label="run b", color="C1", agent_lines=False
    )
    assert [line.get_label() for line in ax.lines] == ["run a", "run b"], "medians only, without agent lines"
    assert all(line.get_marker() == "o" for line in ax.lines), "few evaluations: every point marked"
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts.count("interquartile range") == 1 and {"run a", "run b"} <= set(texts)
    assert ax.get_ylabel() == "return"
    fig = plot_reward_curves(torch.arange(30), -torch.rand(30, 2) * 100, signed_log_scale=True, title="t")
    ax = fig.axes[0]
    assert ax.get_ylabel() == "sign(r) log(1+|r|)" and ax.lines[0].get_marker() in (None, "None")
    assert ax.get_title() == "t" and (ax.lines[0].get_ydata() < 0).all()
    plt.close("all")


def test_population_snapshots_draw_every_agent_in_its_colour_in_each_panel():
    snapshots = {"before": torch.zeros(3, 5, 2), "after": torch.ones(3, 5, 2)}
    fig = plot_population_snapshots(
        POINT_LAYOUT, snapshots, highlight=1, lengths={"after": torch.tensor([5, 2, 5])}
    )
    assert [ax.get_title() for ax in fig.axes] == ["before", "after"]
    for ax in fig.axes:
        assert [line.get_color() for line in ax.lines] == ["C0", "C1", "C2"]
        assert [line.get_linewidth() for line in ax.lines] == [1.0, 2.6, 1.0], (
            "the highlighted agent is thicker"
        )
        assert len(ax.texts) == 1, "an arrow to the highlighted agent's end"
    assert [len(line.get_xdata()) for line in fig.axes[1].lines] == [5, 2, 5]
    assert fig.axes[1].get_legend() is not None and fig.axes[0].get_legend() is None
    with pytest.raises(ValueError, match="snapshots"):
        plot_population_snapshots(POINT_LAYOUT, {})
    plt.close(fig)


def test_timeline_colours_each_evaluation_by_route_and_marks_goals_and_selections():
    rows = [
        {"iteration": i, "phase": "eval", "agent": a, "success": i == 20 and a == 0, "route": r}
        for i in (10, 20)
        for a, r in ((0, "above"), (1, "below"))
    ]
    rows.append({"iteration": 20, "phase": "post", "agent": 1, "success": False, "route": None})
    fig = plot_timeline(rows, selections=[20], title="run")
    ax = fig.axes[0]
    (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
    assert np.asarray(mesh.get_array()).reshape(2, 2).tolist() == [[0, 0], [1, 1]], "a colour per route class"
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend[:3] == ["above", "below", "no route class"]
    goals, post = [c.get_offsets().tolist() for c in ax.collections if not isinstance(c, QuadMesh)]
    assert goals == [[15.0, 0.0]], "agent 0 at the goal in the cell from 10 to 20"
    assert post == [[22.0, 1.0]], "the population after the selection, just after its line"
    assert [line.get_xdata()[0] for line in ax.lines] == [20], "one dashed line per selection"
    assert [t.get_text() for t in ax.get_yticklabels()] == ["agent 0", "agent 1"] and ax.yaxis_inverted()
    assert ax.get_title() == "run"
    with pytest.raises(ValueError, match="phase 'eval'"):
        plot_timeline(rows[-1:])
    plt.close(fig)
