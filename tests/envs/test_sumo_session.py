"""SumoSession: one simulation per process, always released, errors that name the simulation state."""

from __future__ import annotations

import gc

import libsumo
import pytest
import torch

from torchrl_htse.envs import IntersectionEnv, SumoSimulationError
from torchrl_htse.envs._sumo_network import DEFAULT_ROUTE_FILE

pytestmark = pytest.mark.usefixtures("sumo_is_released")


def test_second_simulation_in_one_process_is_refused():
    second = IntersectionEnv(3, seed=0)
    try:
        with IntersectionEnv(2, seed=0) as first:
            first.reset()
            with pytest.raises(SumoSimulationError, match=r"IntersectionEnv\(num_envs=2\) already runs one"):
                second.reset()
            assert first.started and not second.started
            td = first.rollout(3)  # the first simulation is untouched
            assert td.shape == (2, 3)
        second.reset()  # free once the first is closed
        assert second.started
    finally:
        second.close(raise_if_closed=False)


def test_close_always_releases_sumo_and_can_restart():
    env = IntersectionEnv(2, seed=0)
    try:
        env.close(raise_if_closed=False)  # never started
        env.reset()
        assert libsumo.isLoaded()
        env.close()
        assert not libsumo.isLoaded() and not env.started
        env.close(raise_if_closed=False)  # twice is fine
        td = env.reset()  # a closed env starts SUMO again on reset
        assert td["position"].shape == (2, 2)
    finally:
        env.close(raise_if_closed=False)


def test_an_env_dropped_without_close_does_not_block_the_next():
    env = IntersectionEnv(2, seed=0)
    env.reset()
    del env
    gc.collect()
    with IntersectionEnv(3, seed=0) as other:
        assert other.reset()["position"].shape == (3, 2)


def test_sumo_error_names_the_simulation_state_and_close_still_releases():
    env = IntersectionEnv(3, seed=0)
    try:
        td = env.rollout(5)[..., -1]["next"]
        libsumo.vehicle.remove(env._ego_ids[1])  # pull the ego out behind the env's back
        with pytest.raises(
            SumoSimulationError,
            match=r"while stepping \(simulation time 0.5 s, 3 intersections, episode steps 5-5 of 200.*ego1.* is not known",
        ):
            env.step(td.set("action", torch.zeros(3, 1)))
    finally:
        env.close(raise_if_closed=False)
    assert not libsumo.isLoaded()


def test_network_sumo_rejects_gives_a_clear_error(tmp_path):
    routes = DEFAULT_ROUTE_FILE.read_text().replace('edges="WC CE"', 'edges="WC nowhere"')
    (tmp_path / "bad.rou.xml").write_text(routes)
    with IntersectionEnv(2, route_file=tmp_path / "bad.rou.xml", seed=0) as env:
        with pytest.raises(SumoSimulationError, match=r"SUMO could not start.*nowhere"):
            env.reset()
        assert not libsumo.isLoaded() and not env.started
