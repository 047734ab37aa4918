"""Driving styles of the intersection: the scripted drivers and how style_class classifies them."""

from __future__ import annotations

import pytest
from helpers import constant, styles_of

from torchrl_htse.envs import (
    INTERSECTION_STYLES,
    CrossingTraffic,
    IntersectionEnv,
    intersection_style_class,
    scripted_rollout,
)

LATE = CrossingTraffic(cars=2, first_arrival=(6.5, 9.0))  # always safe to rush ahead of it


NONE = CrossingTraffic(cars=0)


pytestmark = pytest.mark.usefixtures("sumo_is_released")


def test_scripted_rush_is_classified_rush():
    with IntersectionEnv(16, traffic=LATE, seed=0) as env:
        td = scripted_rollout(env, "rush")
    assert styles_of(td) == {"rush": 16}
    assert td["next", "terminated"].any(-2).all() and not td["next", "collision"].any()


def test_scripted_wait_is_classified_wait_and_never_collides():
    with IntersectionEnv(32, traffic=CrossingTraffic(cars=2, first_arrival=(5.0, 9.0)), seed=0) as env:
        td = scripted_rollout(env, "wait")
    assert styles_of(td) == {"wait": 32}
    assert not td["next", "collision"].any() and td["next", "terminated"].any(-2).all()
    speed = td["next", "speed"].squeeze(-1)
    assert (speed.amin(-1) < 0.5).all() and (speed.amax(-1) > 10).all(), "slows down, then accelerates"


def test_blind_rush_collides_under_dense_traffic_and_waiting_does_not():
    with IntersectionEnv(32, traffic=CrossingTraffic.dense(), seed=0) as env:
        rush = scripted_rollout(env, "rush")
        wait = scripted_rollout(env, "wait")
    assert styles_of(rush) == {"collision": 32}
    assert styles_of(wait) == {"wait": 32}


def test_rushing_is_sometimes_safe_and_sometimes_not_in_default_traffic():
    with IntersectionEnv(64, seed=0) as env:
        td = scripted_rollout(env, "rush")
    counts = styles_of(td)
    assert 5 <= counts["collision"] <= 40 and counts["rush"] >= 10, counts


def test_style_class_counts_only_the_first_episode_and_collision_first():
    with IntersectionEnv(4, traffic=CrossingTraffic.dense(), seed=0) as env:
        td = env.rollout(150, constant(1.0), break_when_any_done=False)  # auto-reset after the collision
    assert (intersection_style_class(td) == INTERSECTION_STYLES.index("collision")).all()
    assert (IntersectionEnv.style_class(td) == intersection_style_class(td)).all()
    with IntersectionEnv(2, traffic=NONE, seed=0) as env:
        td = env.rollout(40, constant(-1.0))
    assert styles_of(td) == {"stall": 2}
    with pytest.raises(ValueError, match="trajectories"):
        intersection_style_class(td.exclude(("next", "traffic_position")))
