"""The batched locomotion tasks step exactly as gymnasium's v5 environments and grade as QDax does."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_htse.envs import (
    ANT_OMNI,
    ANTMAZE,
    ANTMAZE_LAYOUT,
    HALFCHEETAH_UNI,
    WALKER2D_UNI,
    LocomotionEnv,
    LocomotionSpec,
    antmaze_route_class,
)
from torchrl_htse.envs._locomotion import ANT, HALFCHEETAH, WALKER2D, robot_model
from torchrl_htse.tasks import get_task

GYMNASIUM = [
    (ANT_OMNI, "Ant-v5", {"include_cfrc_ext_in_observation": False, "contact_cost_weight": 0.0}),
    (WALKER2D_UNI, "Walker2d-v5", {}),
    (HALFCHEETAH_UNI, "HalfCheetah-v5", {}),
]


@pytest.mark.parametrize(("spec", "gym_id", "kwargs"), GYMNASIUM, ids=[g[1] for g in GYMNASIUM])
def test_each_copy_steps_as_gymnasiums_own_env(spec, gym_id, kwargs):
    """Same start and actions: the same observations, rewards and end as gymnasium, in every copy of a batch."""
    reference = gym.make(gym_id, **kwargs).unwrapped
    reference.reset(seed=0)
    env = LocomotionEnv(spec, 3, seed=0)
    env.reset()
    sim = env.simulator
    sim.qpos[:] = reference.data.qpos
    sim.qvel[:] = reference.data.qvel
    sim.x_before[:] = reference.data.qpos[0]
    rng = np.random.default_rng(0)
    for _ in range(60):
        # float32 actions, as a TorchRL policy gives them: gymnasium then steps with the very same controls
        action = rng.uniform(-1.0, 1.0, reference.action_space.shape).astype(np.float32).astype(np.float64)
        obs, reward, terminated, _, info = reference.step(action)
        td = env.step(TensorDict({"action": torch.tensor(action, dtype=torch.float32).expand(3, -1)}, [3]))
        if spec.reward == "survive":
            reward -= info["reward_forward"]  # QDax's ant_omni: no forward term
        # the copies start without the solver's warm start, so the two drift apart at the solver's tolerance
        np.testing.assert_allclose(
            td["next", "observation"].numpy(), np.tile(obs, (3, 1)), rtol=1e-4, atol=1e-4
        )
        np.testing.assert_allclose(td["next", "reward"].squeeze(-1).numpy(), reward, rtol=1e-4, atol=1e-4)
        assert td["next", "terminated"].squeeze(-1).tolist() == [terminated] * 3
        if terminated:
            break
    env.close()


@pytest.mark.parametrize("robot", [ANT, WALKER2D, HALFCHEETAH], ids=lambda r: r.name)
def test_a_foots_touch_sensor_reads_exactly_its_ground_contacts_with_force(robot):
    """The feet descriptor's contacts are MuJoCo's: a foot touches when one of its contacts pushes."""
    model = robot_model(robot)
    data = mujoco.MjData(model)
    feet = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name) for name in robot.feet]
    rng, force, touches = np.random.default_rng(0), np.zeros(6), 0
    for step in range(300):
        data.ctrl[:] = rng.uniform(-1.0, 1.0, model.nu)
        mujoco.mj_step(model, data)
        mujoco.mj_forward(model, data)  # the sensors of the state reached
        pushing = np.zeros(len(feet), dtype=bool)
        for i, contact in enumerate(data.contact[: data.ncon]):
            mujoco.mj_contactForce(model, data, i, force)
            for k, foot in enumerate(feet):
                pushing[k] |= foot in (contact.geom1, contact.geom2) and force[0] > 0
        assert np.array_equal(data.sensordata[: len(feet)] > 0, pushing), f"step {step}"
        touches += pushing.sum()
        if step % 100 == 99:
            mujoco.mj_resetData(model, data)
    assert touches > 0


def test_a_robot_in_the_air_touches_nothing():
    walker = LocomotionEnv(WALKER2D_UNI, 1, seed=0)
    walker.reset()
    walker.simulator.qpos[0, 1] += 3.0  # lifted 3 m: the first steps are a fall
    for _ in range(5):
        walker.simulator.step(np.zeros((1, 6)))
    assert walker.simulator.feet_contact_fraction().tolist() == [[0.0, 0.0]]


def test_the_feet_behaviour_is_the_running_share_and_ends_in_the_descriptor_box():
    env = LocomotionEnv(WALKER2D_UNI, (2, 2), seed=1)
    td = env.rollout(30)
    shares = td["next", "position"]
    assert shares.shape[-1] == 2 and ((shares >= 0) & (shares <= 1)).all()
    assert env.reset()["position"].abs().sum() == 0, "a fresh episode starts with no contacts counted"


def test_a_falling_robot_terminates_and_a_cheetah_never_does():
    env = LocomotionEnv(WALKER2D_UNI, 4, seed=0)
    td = env.rollout(250, break_when_any_done=False)
    ended = td["next", "terminated"].squeeze(-1).any(-1)
    assert ended.all(), "a walker that does nothing falls within 250 steps"
    cheetah = LocomotionEnv(HALFCHEETAH_UNI, 2, seed=0)
    td = cheetah.reset()
    for step in range(250):
        td = cheetah.step(td.set("action", torch.ones(2, 6)))["next"]
        assert not td["terminated"].any() and td["truncated"].all() == (step == 249)


def test_partial_resets_leave_the_other_copies_alone_and_state_round_trips():
    env = LocomotionEnv(ANT_OMNI, 3, seed=0)
    td = env.reset().set("action", torch.full((3, 8), 0.5))
    for _ in range(5):
        td = env.step(td)["next"].set("action", torch.full((3, 8), 0.5))
    before = env.simulator.qpos.copy()
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False], [False]])}, [3]))
    assert np.array_equal(env.simulator.qpos[1:], before[1:]) and env.simulator.steps.tolist() == [0, 5, 5]
    saved = env.simulation_state()
    first = env.step(td.clone())["next", "observation"]
    env.load_simulation_state(saved)
    assert torch.equal(env.step(td.clone())["next", "observation"], first)


def test_the_ant_maze_has_its_walls_its_start_and_its_goal():
    model = robot_model(ANT, ANTMAZE_LAYOUT.boundary_walls(2.0) + ANTMAZE_LAYOUT.walls)
    walls = [model.geom(i) for i in range(model.ngeom) if model.geom(i).name.startswith("wall_")]
    assert len(walls) == 5
    inner = walls[-1]
    assert inner.pos[:2].tolist() == [-2.0, 0.0] and inner.size[:2].tolist() == [4.0, 2.0]
    env = LocomotionEnv(ANTMAZE, 2, seed=0)
    td = env.reset()
    assert torch.allclose(td["position"], torch.tensor([[-4.0, 4.0]] * 2), atol=0.11)
    assert td["observation"].shape == (2, 29) and torch.equal(td["observation"][:, :2], td["position"])
    env.simulator.qpos[0, :2] = ANTMAZE_LAYOUT.goal  # put the first ant on the goal
    out = env.step(td.set("action", torch.zeros(2, 8)))["next"]
    assert out["terminated"].squeeze(-1).tolist() == [True, False]
    assert out["reward"][1].item() == pytest.approx(-8.0, abs=0.2), "minus the distance to the goal"


def test_a_straight_walk_into_the_wall_gets_no_farther_than_the_start_arm():
    path = torch.stack([torch.linspace(-4.0, -4.0, 10), torch.linspace(4.0, 1.5, 10)], -1)[None]
    round_the_u = torch.tensor([[[-4.0, 4.0], [4.0, 4.0], [4.0, -4.0], [-4.0, -4.0]]])
    assert antmaze_route_class(path).tolist() == [0]
    assert antmaze_route_class(round_the_u).tolist() == [6]


def test_the_tasks_are_registered_with_qdax_offsets_and_boxes():
    omni = get_task("ant_omni")
    assert omni.arena == (-30.0, 30.0, -30.0, 30.0) and omni.qd_offset == -3.0 * 250
    assert get_task("walker2d_uni").qd_offset == pytest.approx(-1.413 * 250)
    assert get_task("halfcheetah_uni").qd_offset == pytest.approx(-9.231 * 250)
    assert get_task("antmaze").success is not None and omni.success is None
    assert get_task("walker2d_uni").dims() == {"observation": 17, "action": 6, "behaviour": 2}
    assert omni.defaults_for("htse")["envs_per_agent"] == 8


def test_bad_specs_and_inputs_are_refused():
    with pytest.raises(ValueError, match="reward must be"):
        LocomotionSpec(name="x", robot=ANT, max_steps=10, reward="fast", behaviour="xy")
    with pytest.raises(ValueError, match="planar robot"):
        LocomotionSpec(name="x", robot=WALKER2D, max_steps=10, reward="forward", behaviour="xy")
    with pytest.raises(ValueError, match="device must be 'cpu'"):
        LocomotionEnv(ANT_OMNI, 2, device="cuda")
    env = LocomotionEnv(ANT_OMNI, 2, seed=0)
    td = env.reset()
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(td.set("action", torch.zeros(2, 6)))
    with pytest.raises(ValueError, match="action must be finite"):
        env.step(td.set("action", torch.full((2, 8), float("nan"))))
