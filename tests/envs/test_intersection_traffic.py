"""CrossingTraffic: cars arrive when drawn, differ per episode, and bad settings name the field."""

from __future__ import annotations

import pytest
from helpers import constant

from torchrl_htse.envs import CrossingTraffic, IntersectionEnv

pytestmark = pytest.mark.usefixtures("sumo_is_released")


def test_crossing_car_arrives_on_time():
    """A car drawn to arrive at t = 6 s crosses the ego's lane centre at step 60."""
    traffic = CrossingTraffic(cars=1, first_arrival=(6.0, 6.0), directions="south")
    with IntersectionEnv(1, traffic=traffic, seed=0) as env:
        td = env.rollout(80, constant(-1.0))
    car_y = td["next", "traffic_position"][0, :, 0, 1]  # index i holds the state after step i + 1
    assert car_y[59].item() == pytest.approx(-1.6, abs=0.01)
    assert car_y[58] > -1.6 > car_y[60]
    assert (td["next", "traffic_position"][0, :, 0, 0] == -1.6).all()


def test_traffic_is_random_per_episode():
    with IntersectionEnv(32, seed=0) as env:
        first = env.reset()["traffic_position"]
        second = env.reset()["traffic_position"]
    assert first[:, 0, 1].abs().std() > 10, "arrival times differ between copies"
    assert (first - second).abs().amax((-2, -1)).min() > 0.1, "and between episodes"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"cars": -1}, "cars"),
        ({"first_arrival": (5.0, 4.0)}, "first_arrival"),
        ({"headway": (0.0, 1.0)}, "headway"),
        ({"directions": "east"}, "directions"),
    ],
)
def test_bad_traffic_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=f"traffic.{field}"):
        CrossingTraffic(**kwargs)
