"""TrajectoryHold: behaviour cloning toward an agent's own anchored episode, and PopulationPPO's regularizer."""

from __future__ import annotations

import pytest
import torch
from helpers import collect_point_batch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_htse.envs import PointEnv
from torchrl_htse.experiment import make_critics
from torchrl_htse.modules import make_population_actor
from torchrl_htse.population import PopulationPPO, TrajectoryHold

N = 3


def make_actor(seed: int = 0, hidden: int = 16):
    torch.manual_seed(seed)

    def net():
        mlp = nn.Sequential(nn.Linear(6, hidden), nn.Tanh(), nn.Linear(hidden, 4), NormalParamExtractor())
        return TensorDictModule(mlp, ["observation"], ["loc", "scale"])

    return make_population_actor([net() for _ in range(N)], PointEnv(1).action_spec_unbatched)


def episodes(actor, steps: int = 30) -> TensorDict:
    """One deterministic episode per agent, ``[N, T]``, with a mask like an evaluation's."""
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        rollout = PointEnv((N, 1), seed=0).rollout(steps, actor)[:, 0]
    rollout.set(("collector", "mask"), torch.ones(N, steps, dtype=torch.bool))
    return rollout


def deterministic_actions(actor, observation):
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        return actor(TensorDict(observation=observation, batch_size=observation.shape[:2]))["action"]


def test_hold_is_zero_on_the_anchor_and_pulls_a_moved_agent_back():
    actor = make_actor()
    episode = episodes(actor)
    hold = TrajectoryHold(actor, coef=1.0, duration=None)
    hold.anchor(0, episode[0], iteration=0)
    assert hold()["loss_hold"].item() < 1e-10  # the agent does what it did
    population = actor.module[0]
    with torch.no_grad():  # "training" moves every agent
        for p in population.params.values(True, True):
            p.add_(0.3 * torch.randn_like(p))
    moved = hold()["loss_hold"].item()
    assert moved > 1e-3
    params = list(population.params.values(True, True))
    others_before = [p[1:].detach().clone() for p in params]
    optimizer = torch.optim.Adam(params, lr=1e-2)
    for _ in range(200):
        optimizer.zero_grad()
        hold()["loss_hold"].backward()
        optimizer.step()
    assert hold()["loss_hold"].item() < 0.05 * moved
    observation = episode["observation"]
    gap = (deterministic_actions(actor, observation)[0] - episode["action"][0]).abs().max()
    assert gap < 0.1
    # agents without an anchor get no gradient from the hold
    for before, p in zip(others_before, params):
        torch.testing.assert_close(p[1:].detach(), before)


def test_weights_fade_over_the_duration_and_release_ends_the_hold():
    actor = make_actor()
    episode = episodes(actor)
    hold = TrajectoryHold(actor, coef=2.0, duration=10)
    hold.anchor(1, episode[1], iteration=5)
    hold.set_iteration(5)
    torch.testing.assert_close(hold.weights(), torch.tensor([0.0, 2.0, 0.0]))
    hold.set_iteration(10)
    torch.testing.assert_close(hold.weights(), torch.tensor([0.0, 1.0, 0.0]))
    hold.set_iteration(20)
    torch.testing.assert_close(hold.weights(), torch.zeros(N))
    assert hold()["hold_agents"].item() == 0
    forever = TrajectoryHold(actor, coef=2.0, duration=None)
    forever.anchor(2, episode[2], iteration=0)
    forever.set_iteration(10_000)
    torch.testing.assert_close(forever.weights(), torch.tensor([0.0, 0.0, 2.0]))
    forever.release(2)
    torch.testing.assert_close(forever.weights(), torch.zeros(N))


def test_renew_restarts_the_weight_on_the_same_episode_and_labels_follow_the_anchor():
    actor = make_actor()
    episode = episodes(actor)
    hold = TrajectoryHold(actor, coef=2.0, duration=10)
    hold.anchor(0, episode[0], iteration=0, label=3)
    hold.anchor(1, episode[1], iteration=0)
    assert (hold.label_of(0), hold.label_of(1), hold.label_of(2)) == (3, None, None)
    hold.set_iteration(10)
    torch.testing.assert_close(hold.weights(), torch.zeros(N))  # faded out
    hold.renew(0, iteration=10)
    torch.testing.assert_close(hold.weights(), torch.tensor([2.0, 0.0, 0.0]))
    torch.testing.assert_close(hold.anchor_of(0)["episode"]["action"], episode[0]["action"])
    saved = hold.anchor_of(0)
    assert saved["label"] == 3 and saved["iteration"] == 10
    hold.set_anchor(2, saved)  # an anchor moved to another slot keeps its label
    assert hold.label_of(2) == 3
    hold.release(0)
    assert hold.label_of(0) is None and not hold.is_held(0)
    with pytest.raises(ValueError, match="renew: agent 0 has no anchor"):
        hold.renew(0, iteration=11)
    with pytest.raises(ValueError, match="label must be None or a non-negative int"):
        hold.anchor(1, episode[1], iteration=0, label=-2)
    state = hold.state_dict()
    del state["labels"]  # a checkpoint from before anchors had labels
    hold.load_state_dict(state)
    assert hold.label_of(2) is None and hold.is_held(2)


def test_only_valid_steps_are_held_and_longer_episodes_widen_the_storage():
    actor = make_actor()
    episode = episodes(actor, steps=30)
    short = episode[0, :10].clone()
    short.set(("collector", "mask"), torch.arange(10) < 4)
    hold = TrajectoryHold(actor, coef=1.0, duration=None, steps=256)
    hold.anchor(0, short, iteration=0)
    assert hold.mask.shape == (N, 10) and hold.mask[0].sum() == 4
    hold.anchor(1, episode[1], iteration=0)  # 30 steps: the storage grows, agent 0's anchor stays
    assert hold.mask.shape == (N, 30) and hold.mask[0].sum() == 4 and hold.mask[1].sum() == 30
    drawn = hold._draw()
    assert drawn[0].max() < 4 and drawn[1].max() < 30
    saved = hold.anchor_of(0)
    assert saved["episode"].batch_size == (4,) and saved["iteration"] == 0
    torch.testing.assert_close(saved["episode"]["observation"], short["observation"][:4])
    assert hold.anchor_of(2) is None


def test_the_plain_tensor_path_equals_the_actor_under_deterministic_exploration():
    actor = make_actor()
    hold = TrajectoryHold(actor, coef=1.0, duration=None)
    assert hold._fast is not None
    observation = torch.randn(N, 7, 6)
    fast = hold.deterministic_action({"observation": observation})
    hold._fast = None
    slow = hold.deterministic_action(TensorDict(observation=observation, batch_size=[N, 7]))
    torch.testing.assert_close(fast, slow)


def test_state_dict_round_trip_gives_the_same_loss():
    actor = make_actor()
    episode = episodes(actor)
    with torch.no_grad():
        for p in actor.module[0].params.values(True, True):
            p.add_(0.1 * torch.randn_like(p))
    hold = TrajectoryHold(actor, coef=1.0, duration=50, generator=torch.Generator().manual_seed(3))
    hold.anchor(0, episode[0], iteration=2)
    hold.anchor(2, episode[2], iteration=4)
    hold.set_iteration(7)
    state = hold.state_dict()
    other = TrajectoryHold(actor, coef=1.0, duration=50)
    other.load_state_dict(state)
    assert other().get("loss_hold").item() == hold()["loss_hold"].item()
    restored = TrajectoryHold(actor, coef=1.0, duration=50)
    restored.set_anchor(1, hold.anchor_of(2))
    assert restored.since.tolist() == [-1, 4, -1]


def test_bad_input_fails_with_the_argument_named():
    actor = make_actor()
    episode = episodes(actor)
    with pytest.raises(ValueError, match="coef"):
        TrajectoryHold(actor, coef=-1.0, duration=None)
    with pytest.raises(ValueError, match="duration"):
        TrajectoryHold(actor, coef=1.0, duration=0)
    hold = TrajectoryHold(actor, coef=1.0, duration=None)
    with pytest.raises(ValueError, match="agent"):
        hold.anchor(N, episode[0], iteration=0)
    with pytest.raises(ValueError, match="episode: expected one trajectory"):
        hold.anchor(0, episode, iteration=0)
    with pytest.raises(ValueError, match="lacks the entries"):
        hold.anchor(0, episode[0].exclude("action"), iteration=0)
    empty = episode[0].clone()
    empty.set(("collector", "mask"), torch.zeros(30, dtype=torch.bool))
    with pytest.raises(ValueError, match="no valid step"):
        hold.anchor(0, empty, iteration=0)


def test_ppo_adds_the_regularizer_on_the_fused_path_and_reports_it():
    actor = make_actor(hidden=16)
    data = collect_point_batch(actor, N, 2, 16)
    plain = PopulationPPO(actor, make_critics(N, 6, (16,)), num_epochs=1, minibatch_size=16)
    assert plain._fused is not None
    hold = TrajectoryHold(actor, coef=1.0, duration=None)
    held = PopulationPPO(actor, make_critics(N, 6, (16,)), num_epochs=1, minibatch_size=16, regularizer=hold)
    assert held._fused is not None  # the hold reads no minibatch
    stats = held.update(data.clone())
    assert stats["loss_hold"].tolist() == [0.0] * N and stats["hold_agents"].tolist() == [0.0] * N
    hold.anchor(0, episodes(actor)[0], iteration=0)
    stats = held.update(data.clone())
    assert stats["hold_agents"].tolist() == [1.0] * N and (stats["loss_hold"] > 0).all()
    with pytest.raises(ValueError, match="regularizer: expected a callable"):
        PopulationPPO(actor, make_critics(N, 6, (16,)), regularizer=3)
    bad = PopulationPPO(
        actor, make_critics(N, 6, (16,)), minibatch_size=16, regularizer=lambda: torch.ones(2)
    )
    with pytest.raises(ValueError, match="regularizer: entry 'loss_regularizer' has shape"):
        bad.update(data.clone())
