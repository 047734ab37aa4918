"""The intersection's figures: speeds per copy and one episode's style."""

from __future__ import annotations

import pytest
from helpers import first_done

from torchrl_htse.envs import (
    CrossingTraffic,
    IntersectionEnv,
    plot_intersection_speeds,
    plot_intersection_style,
    scripted_rollout,
)

pytestmark = pytest.mark.usefixtures("sumo_is_released")


def test_figures_of_a_rollout():
    with IntersectionEnv(3, traffic=CrossingTraffic(cars=2, first_arrival=(5.0, 9.0)), seed=0) as env:
        td = scripted_rollout(env, "wait")
    fig = plot_intersection_speeds(td)
    ax = fig.axes[0]
    assert [line.get_label() for line in ax.lines] == ["wait"] * 3
    episode_end = first_done(td)
    for line, end in zip(ax.lines, episode_end.tolist()):
        assert len(line.get_xdata()) == end + 2, "reset state plus the steps up to the first done"
    fig = plot_intersection_style(td[0])
    assert fig._suptitle.get_text() == "wait"
    distance_axes = fig.axes[1]
    assert len(distance_axes.lines) == 1 + 2, "the ego and each crossing car"
    with pytest.raises(ValueError, match="trajectory"):
        plot_intersection_style(td)
