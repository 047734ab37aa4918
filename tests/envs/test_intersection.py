"""IntersectionEnv on SUMO: specs, observations, dynamics, reward, termination, independent copies,
resets, seeding, bad input, parallel workers.

libsumo runs one simulation per process, so every test closes its env (``with`` blocks), and a
fixture (``sumo_is_released`` in conftest) checks that no simulation is left running after a test."""

from __future__ import annotations

import functools

import libsumo
import numpy as np
import pytest
import torch
from helpers import constant, first_done, styles_of
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

from torchrl_htse.envs import CrossingTraffic, IntersectionEnv, WaitDriver, scripted_rollout
from torchrl_htse.envs._sumo_network import DEFAULT_ROUTE_FILE

LATE = CrossingTraffic(cars=2, first_arrival=(6.5, 9.0))  # always safe to rush ahead of it


NONE = CrossingTraffic(cars=0)


pytestmark = pytest.mark.usefixtures("sumo_is_released")


# -- specs and layout ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("num_envs", [1, 3, (2, 2)])
def test_specs(num_envs):
    with IntersectionEnv(num_envs, seed=0) as env:
        assert not env.started, "SUMO must start lazily, not in __init__"
        check_env_specs(env)
        assert env.started
        shape = (num_envs,) if isinstance(num_envs, int) else num_envs
        td = env.rollout(6)
        assert td["observation"].shape == (*shape, 6, 4 + 5 * 2)
        assert td["next", "position"].shape == (*shape, 6, 2)
        assert td["next", "speed"].shape == (*shape, 6, 1)
        assert td["next", "traffic_position"].shape == (*shape, 6, 2, 2)
        assert td["next", "traffic_mask"].shape == (*shape, 6, 2)
        assert td["next", "collision"].dtype == torch.bool
        assert len(env.observation_fields) == td["observation"].shape[-1]


def test_reset_state_and_observation_layout():
    with IntersectionEnv(4, observed_cars=3, seed=2) as env:
        td = env.reset()
        torch.testing.assert_close(td["position"], torch.tensor([[-50.0, -1.6]]).expand(4, 2))
        torch.testing.assert_close(td["speed"], torch.full((4, 1), 0.5))  # paper: initial speed 0.5 m/s
        obs = td["observation"]
        torch.testing.assert_close(obs[:, :4], torch.tensor([[-1.0, -0.032, 0.5 / 13.89, 0.0]]).expand(4, 4))
        cars = obs[:, 4:].reshape(4, 3, 5)
        assert (cars[:, :2, 4] == 1).all() and (cars[:, 2] == 0).all(), (
            "2 cars present, the third slot padded"
        )
        # observed cars are the traffic cars, scaled, nearest first
        ego = td["position"][:, None]
        dist = (cars[:, :2, :2] * 50 - ego).norm(dim=-1)
        assert (dist[:, 0] <= dist[:, 1]).all()
        pos = td["traffic_position"]
        for k in range(4):
            for row in cars[k, :2, :2] * 50:
                assert (pos[k] - row).norm(dim=-1).min() < 1e-3
        # crossing cars drive on the major road, one lane each way, at full speed towards the junction
        torch.testing.assert_close(pos[..., 0].abs(), torch.full((4, 2), 1.6))
        vy = cars[:, :2, 3]
        assert torch.allclose(vy.abs(), torch.ones_like(vy))
        assert (torch.sign(vy) == -torch.sign(cars[:, :2, 1])).all(), "cars drive towards the junction"


# -- dynamics, reward, termination ---------------------------------------------------------------------------
def test_action_scales_to_the_car_limits():
    with IntersectionEnv(3, traffic=NONE, seed=0) as env:
        td = env.reset()
        td["action"] = torch.tensor([[1.0], [-1.0], [5.0]])
        speed = env.step(td)["next", "speed"].squeeze(-1)
        # +1: accel 3 m/s^2 for 0.1 s; -1: braking clips at 0; out-of-range actions are clipped to [-1, 1]
        torch.testing.assert_close(speed, torch.tensor([0.8, 0.0, 0.8]))
        td = env.reset()
        for _ in range(80):
            td["action"] = torch.ones(3, 1)
            td = env.step(td)["next"]
        assert (td["speed"] == 13.89).all(), "speed saturates at the ego's max speed"
        td["action"] = torch.full((3, 1), -0.5)
        torch.testing.assert_close(env.step(td)["next", "speed"], torch.full((3, 1), 13.89 - 0.3))  # decel 6


def test_reward_is_scaled_squared_distance_plus_collision_penalty():
    with IntersectionEnv(64, traffic=CrossingTraffic.dense(), seed=0) as env:
        td = env.rollout(200, constant(1.0), break_when_any_done=False, break_when_all_done=True)
    nxt = td["next"]
    goal = torch.tensor([40.0, -1.6])
    distance = -(nxt["position"] - goal).square().sum(-1, keepdim=True) / 90.0**2
    expected = distance - 50.0 * nxt["collision"].float()
    alive = (nxt["done"].long().cumsum(-2) - nxt["done"].long()) == 0
    torch.testing.assert_close(nxt["reward"][alive], expected[alive])
    assert nxt["collision"][alive].any(), "dense traffic must produce collisions"
    torch.testing.assert_close(
        td["next", "reward"][:, 0],
        -((td["next", "position"][:, 0] - goal).square().sum(-1, keepdim=True)) / 8100,
    )


def test_goal_terminates_and_step_limit_truncates():
    with IntersectionEnv(2, traffic=NONE, max_steps=300, seed=0) as env:
        td = env.rollout(300, constant(1.0))
        assert td.shape[-1] == 86  # full throttle reaches the goal after 8.6 s
        last = td["next"][:, -1]
        assert last["terminated"].all() and not last["truncated"].any() and not last["collision"].any()
        assert (last["position"][:, 0] >= 40).all() and (td["next", "position"][:, -2, 0] < 40).all()
        again = env.reset()  # back from past the junction to the start
        assert (again["position"][:, 0] == -50).all() and (again["speed"] == 0.5).all()
        nxt = env.step(again.set("action", torch.ones(2, 1)))["next"]
        torch.testing.assert_close(nxt["position"][:, 0], torch.full((2,), -50 + 0.08))
    with IntersectionEnv(2, traffic=NONE, max_steps=25, seed=0) as env:
        td = env.rollout(100, constant(-1.0))
    assert td.shape[-1] == 25
    assert td["next", "truncated"][:, -1].all() and not td["next", "terminated"].any()


def test_frame_skip_repeats_the_action_and_keeps_every_collision():
    with IntersectionEnv(2, traffic=NONE, frame_skip=3, seed=0) as env:
        assert env.dt == pytest.approx(0.3)
        td = env.reset().set("action", torch.ones(2, 1))
        torch.testing.assert_close(env.step(td)["next", "speed"], torch.full((2, 1), 0.5 + 3 * 0.3))
    returns = {}
    for skip in (1, 3):  # the same drive gives the same return: rewards are summed over the SUMO steps
        with IntersectionEnv(2, traffic=NONE, frame_skip=skip, max_steps=300, seed=0) as env:
            td = env.rollout(300, constant(1.0))
        returns[skip] = td["next", "reward"].sum((-2, -1))
        assert td["next", "terminated"][:, -1].all()
    assert td.shape[-1] == 29  # 86 SUMO steps in env steps of 3
    torch.testing.assert_close(returns[1], returns[3])
    with IntersectionEnv(16, traffic=CrossingTraffic.dense(), frame_skip=3, seed=0) as env:
        td = scripted_rollout(env, "rush")
    assert styles_of(td) == {"collision": 16}, "no collision may fall between two env steps"
    end = first_done(td)
    assert td["next", "collision"].squeeze(-1).gather(-1, end[:, None]).all()
    assert (td["next", "reward"].squeeze(-1).gather(-1, end[:, None]) < -50).all()


# -- batch independence, resets, seeding -----------------------------------------------------------------------
def test_one_copys_collision_does_not_end_anothers_episode():
    def run(action0: float):
        with IntersectionEnv(2, traffic=CrossingTraffic.dense(), seed=4) as env:
            actions = torch.tensor([[action0], [-1.0]])
            return env.rollout(120, lambda td: td.set("action", actions.clone()), break_when_any_done=False)

    crash, calm = run(1.0), run(-1.0)
    crash_step = int(crash["next", "collision"][0].squeeze(-1).float().argmax())
    assert crash["next", "collision"][0, crash_step] and crash["next", "terminated"][0, crash_step]
    assert not crash["next", "done"][1].any(), "copy 1 must not be done when copy 0 collides"
    assert crash["next", "position"][0, crash_step + 1, 0] < -49, "copy 0 is reset after its collision"
    # copy 1 sees exactly the same episode whatever copy 0 does
    for key in ["position", "speed", "traffic_position", "traffic_mask", "observation", "reward"]:
        torch.testing.assert_close(crash["next", key][1], calm["next", key][1])


def test_partial_reset_only_touches_masked_copies():
    with IntersectionEnv(4, seed=0) as env:
        td = env.reset()
        for _ in range(20):
            td["action"] = torch.ones(4, 1)
            td = env.step(td)["next"]
        before = td.clone()
        mask = torch.tensor([True, False, True, False]).unsqueeze(-1)
        out = env.reset(td.clone().set("_reset", mask))
        keep, reset = ~mask.squeeze(-1), mask.squeeze(-1)
        for key in ["position", "speed", "traffic_position", "observation"]:
            torch.testing.assert_close(out[key][keep], before[key][keep])
        assert (out["position"][reset, 0] == -50).all() and (out["speed"][reset] == 0.5).all()
        assert not torch.allclose(out["traffic_position"][reset], before["traffic_position"][reset])
        # the untouched copies carry on where they were
        td = out.set("action", torch.ones(4, 1))
        nxt = env.step(td)["next"]
        assert (nxt["position"][keep, 0] > before["position"][keep, 0]).all()
        np.testing.assert_array_equal(env._steps, [1, 21, 1, 21])


def test_reset_after_collision_and_after_the_ego_left_the_road():
    with IntersectionEnv(2, traffic=CrossingTraffic.dense(), seed=1) as env:
        td = env.reset()
        collided = torch.zeros(2, dtype=torch.bool)
        for _ in range(250):  # keep driving past the collision and off the end of the road
            td["action"] = torch.ones(2, 1)
            td = env.step(td)["next"]
            collided |= td["collision"].squeeze(-1)
        assert collided.all()
        assert not env._ego_present.any(), "the egos drove off the end of the road"
        td = env.reset()
        assert (td["position"][:, 0] == -50).all() and not td["collision"].any()
        td = env.rollout(200, WaitDriver(env), auto_reset=False, tensordict=td)
        assert not td["next", "collision"].any()
        assert (td["next", "terminated"][:, -1]).all(), "the new episode reaches the goal"


def test_same_seed_same_episodes_other_seed_other_traffic():
    actions = torch.rand(60, 3, 1, generator=torch.Generator().manual_seed(0)) * 2 - 1

    def run(seed):
        with IntersectionEnv(3, seed=seed) as env:
            it = iter(actions)
            return env.rollout(60, lambda td: td.set("action", next(it)), break_when_any_done=False)

    a, b, c = run(7), run(7), run(8)
    for key in ["observation", "position", "traffic_position", "reward", "done"]:
        torch.testing.assert_close(a["next", key], b["next", key])
    assert not torch.allclose(a["next", "traffic_position"], c["next", "traffic_position"])
    with IntersectionEnv(3) as env:  # set_seed after construction works the same
        env.set_seed(7)
        it = iter(actions)
        d = env.rollout(60, lambda td: td.set("action", next(it)), break_when_any_done=False)
    torch.testing.assert_close(a["next", "observation"], d["next", "observation"])


def test_step_before_reset_is_refused():
    with IntersectionEnv(1, seed=0) as env:
        td = env.fake_tensordict().set("action", torch.zeros(1, 1))
        with pytest.raises(RuntimeError, match="before reset"):
            env._step(td)


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"net_file": "/no/such/intersection.net.xml"}, "net_file"),
        ({"route_file": "/no/such/intersection.rou.xml"}, "route_file"),
        ({"net_file": DEFAULT_ROUTE_FILE}, "net_file"),  # valid XML, but not a network
        ({"num_envs": 0}, "num_envs"),
        ({"num_envs": (2, 0)}, "num_envs"),
        ({"num_envs": 2.5}, "num_envs must be a positive int or a tuple of positive ints, got 2.5"),
        ({"seed": -1}, "seed must be None or an int >= 0, got -1"),
        ({"seed": 1.5}, "seed must be None or an int >= 0, got 1.5"),
        ({"device": "gpu"}, "device must be a torch device such as 'cpu' or 'cuda', got 'gpu'"),
        ({"observed_cars": -1}, "observed_cars"),
        ({"max_steps": 0}, "max_steps"),
        ({"step_length": 0.0}, "step_length"),
        ({"frame_skip": 0}, "frame_skip"),
        ({"start_x": -99.0}, "start_x"),
        ({"start_x": 0.0}, "start_x"),
        ({"goal_x": -5.0}, "goal_x"),
        ({"initial_speed": 20.0}, "initial_speed"),
        ({"collision_reward": float("nan")}, "collision_reward"),
        ({"position_scale": -1.0}, "position_scale"),
        ({"traffic": "dense"}, "traffic"),
        ({"traffic": CrossingTraffic(cars=6, first_arrival=(4.0, 9.0), headway=(2.0, 4.0))}, "traffic"),
        ({"traffic": CrossingTraffic(cars=1, first_arrival=(0.5, 1.0))}, "traffic"),
    ],
)
def test_bad_arguments_name_the_argument(kwargs, argument):
    kwargs = {"num_envs": 2, **kwargs}
    with pytest.raises(ValueError, match=argument):
        IntersectionEnv(**kwargs)


def test_a_cuda_device_without_cuda_is_refused_naming_the_device(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # as on a CPU-only machine, on any machine
    with pytest.raises(ValueError, match=r"device is 'cuda', but torch\.cuda\.is_available\(\) is False"):
        IntersectionEnv(2, device="cuda")


def test_a_negative_seed_after_construction_is_refused_before_sumo_sees_it():
    with IntersectionEnv(2, seed=0) as env:
        with pytest.raises(ValueError, match="seed must be None or an int >= 0, got -3"):
            env.set_seed(-3)
        env.set_seed(np.int64(3))  # numpy ints are seeds too


def test_malformed_action_is_refused():
    with IntersectionEnv(3, seed=0) as env:
        td = env.reset().set("action", torch.zeros(3, 2))
        with pytest.raises((ValueError, RuntimeError), match="action"):
            env.step(td)
        td = env.reset().set("action", torch.tensor([[0.0], [float("nan")], [1.0]]))
        with pytest.raises(ValueError, match=r"action must be finite.*\[1\]"):
            env.step(td)


# -- parallel workers -----------------------------------------------------------------------------------------
def test_parallel_env_with_a_plain_callable():
    """Each worker process runs its own SUMO; the parent never starts one."""
    env = ParallelEnv(2, functools.partial(IntersectionEnv, 3, traffic=LATE))
    try:
        env.set_seed(0)
        td = env.rollout(5)
        assert td["next", "position"].shape == (2, 3, 5, 2)
        assert not libsumo.isLoaded(), "the parent process must not start SUMO"
        traffic = td["next", "traffic_position"]
        assert not torch.allclose(traffic[0], traffic[1]), "workers are seeded differently"
    finally:
        env.close()


def test_step_after_close_says_closed():
    env = IntersectionEnv(1, seed=0)
    td = env.reset().set("action", torch.zeros(1, 1))
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(td)
