"""Tests of the HTSE meta controller: initialisation from z, DPP selection, mutation."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.envs import PointEnv
from torchrl_htse.experiment import make_critics
from torchrl_htse.htse import MetaController, choose_kept, evaluation_states, trajectory_embedding
from torchrl_htse.modules import TrajectoryVAE, ZConditionedActor, make_population_actor
from torchrl_htse.population import PopulationPPO, TrajectoryHold

N, E = 4, 2


def build(
    num_keep=2,
    theta=0.5,
    interval=3,
    seed=0,
    elitist=False,
    hold_coef=0.0,
    hold_success=False,
    hold_kept=True,
    selection="dpp",
    keep_successful=False,
    hold_first_episode=False,
):
    torch.manual_seed(seed)
    z_actor = ZConditionedActor(6, 2, num_cells=(32,), return_log_prob=True)
    vae = TrajectoryVAE.from_dims(6, hidden_size=8)
    nets = [z_actor.clone_with_fixed_z(torch.zeros(8)).module[0] for _ in range(N)]
    actor = make_population_actor(nets, PointEnv(1).action_spec_unbatched)
    ppo = PopulationPPO(actor, make_critics(N, 6, (16,)), num_epochs=1, minibatch_size=16)
    collector = PopulationCollector(
        PointEnv((N, E), seed=0), actor, frames_per_batch=N * E * 20, eval_env=PointEnv((N, 1), seed=1)
    )
    hold = TrajectoryHold(actor, coef=hold_coef, duration=interval) if hold_coef > 0 else None
    ppo.regularizer = hold
    controller = MetaController(
        z_actor,
        vae,
        collector,
        ppo,
        num_keep=num_keep,
        interval=interval,
        theta=theta,
        window=20,
        route_class=PointEnv.route_class,
        generator=torch.Generator().manual_seed(seed),
        elitist=elitist,
        hold=hold,
        hold_success=hold_success,
        hold_kept=hold_kept,
        selection=selection,
        keep_successful=keep_successful,
        hold_first_episode=hold_first_episode,
    )
    return controller


def agent_z(controller, agent):
    return controller.collector.population.get_agent(agent)["module", "z"]


def test_initialize_gives_every_agent_its_own_z():
    controller = build()
    z = controller.initialize()
    assert z.shape == (N, 8)
    assert torch.cdist(z, z)[~torch.eye(N, dtype=torch.bool)].min() > 0.1
    for i in range(N):
        torch.testing.assert_close(agent_z(controller, i), z[i])
    controller.collector.shutdown()


def test_initialised_agent_acts_like_the_z_aligned_policy():
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    controller = build()
    z = controller.initialize()
    obs = torch.randn(N, 5, 6)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        population = controller.collector.policy(TensorDict(observation=obs, batch_size=[N, 5]))["action"]
        for i in range(N):
            direct = controller.z_actor(TensorDict(observation=obs[i], z=z[i].expand(5, 8), batch_size=[5]))[
                "action"
            ]
            torch.testing.assert_close(population[i], direct, atol=1e-5, rtol=1e-5)
    controller.collector.shutdown()


def test_selection_keeps_k_and_mutates_the_rest():
    controller = build(num_keep=2)
    controller.initialize()
    data = next(iter(controller.collector))
    controller.ppo.update(data)  # gives every agent optimiser state
    kept_before = {i: controller.collector.population.get_agent(i).clone() for i in range(N)}
    old_z = controller.z.clone()
    event = controller.select_and_mutate(iteration=3)
    assert len(event.kept) == 2 and len(event.mutated) == N - 2
    assert sorted(event.kept + event.mutated) == list(range(N))
    for i in event.kept:
        torch.testing.assert_close(controller.collector.population.get_agent(i), kept_before[i])
        torch.testing.assert_close(controller.z[i], old_z[i])
    for i in event.mutated:
        assert not torch.allclose(controller.z[i], old_z[i])
        torch.testing.assert_close(agent_z(controller, i), controller.z[i])
    params = [p for p in controller.ppo._params if p.requires_grad]
    steps = controller.ppo.optimizer.agent_steps(params[0])
    assert all(steps[i] == 0 for i in event.mutated) and all(steps[i] > 0 for i in event.kept)
    assert len(event.returns) == N and len(event.embeddings) == N and len(event.route_classes) == N
    controller.collector.shutdown()


def test_selection_drops_a_duplicate_when_seeking_diversity():
    controller = build(num_keep=2, theta=0.0)
    controller.initialize()
    controller.assign(1, controller.z[0].clone())  # agents 0 and 1 now behave identically
    controller.assign(3, controller.z[2].clone())  # and so do agents 2 and 3
    event = controller.select_and_mutate(iteration=3)
    kept = set(event.kept)
    assert len(kept & {0, 1}) == 1 and len(kept & {2, 3}) == 1, event.kept
    controller.collector.shutdown()


def test_step_selects_every_interval():
    controller = build(interval=3)
    controller.initialize()
    events = [controller.step(i) for i in range(1, 7)]
    assert [e is not None for e in events] == [False, False, True, False, False, True]
    assert [e.iteration for e in controller.events] == [3, 6]
    controller.collector.shutdown()


def test_state_dict_round_trip():
    controller = build()
    controller.initialize()
    controller.select_and_mutate(3)
    state = controller.state_dict()
    other = build(seed=1)
    other.load_state_dict(state)
    torch.testing.assert_close(other.z, controller.z)
    assert [e.to_dict() for e in other.events] == [e.to_dict() for e in controller.events]
    torch.testing.assert_close(other.sample_z(2), controller.sample_z(2))
    controller.collector.shutdown()
    other.collector.shutdown()


def test_bad_arguments():
    controller = build()
    with pytest.raises(ValueError, match="num_keep"):
        MetaController(
            controller.z_actor, controller.vae, controller.collector, controller.ppo, num_keep=0, interval=1
        )
    with pytest.raises(ValueError, match="theta"):
        MetaController(
            controller.z_actor,
            controller.vae,
            controller.collector,
            controller.ppo,
            num_keep=1,
            interval=1,
            theta=1.0,
        )
    with pytest.raises(ValueError, match="interval"):
        MetaController(
            controller.z_actor, controller.vae, controller.collector, controller.ppo, num_keep=1, interval=0
        )
    with pytest.raises(ValueError, match="elitist must be a bool"):
        MetaController(
            controller.z_actor, controller.vae, controller.collector, controller.ppo, num_keep=1, interval=1,
            elitist=1,
        )  # fmt: skip
    controller.collector.shutdown()


def test_trajectory_embedding_compares_trajectories():
    vae = TrajectoryVAE.from_dims(6, hidden_size=8)
    a = torch.randn(1, 101, 6)
    states = torch.cat([a, a, torch.randn(1, 101, 6)])
    e = trajectory_embedding(vae, states, window=50)
    assert e.shape == (3, 16)
    torch.testing.assert_close(e.norm(dim=-1), torch.ones(3))
    torch.testing.assert_close(e[0], e[1])
    assert not torch.allclose(e[0], e[2])
    with pytest.raises(ValueError, match="window"):
        trajectory_embedding(vae, states, window=0)


def test_evaluation_states_pads_after_the_episode():
    from tensordict import TensorDict

    obs = torch.arange(10.0).view(2, 1, 5, 1).expand(2, 1, 5, 1).clone()
    mask = torch.tensor([[True] * 5, [True, True, False, False, False]]).view(2, 1, 5)
    td = TensorDict(
        {"observation": obs, ("next", "observation"): obs + 1, ("collector", "mask"): mask}, [2, 1, 5]
    )
    states, lengths = evaluation_states(td)
    assert lengths.tolist() == [6, 3]
    assert states[0, :, 0].tolist() == [0, 1, 2, 3, 4, 5]
    assert states[1, :, 0].tolist() == [5, 6, 7, 7, 7, 7]


def test_selections_evaluate_for_the_given_steps_and_follow_the_selector_protocol():
    from torchrl_htse.experiment import SelectionRecord, Selector, evaluate_population
    from torchrl_htse.tasks import POINT

    controller = build()
    controller.eval_steps = 30  # a rollout of 30 of POINT's 200 steps
    controller.initialize()
    rollout, returns = controller.evaluate()
    assert rollout.shape == (N, 1, 30) and returns.shape == (N,)
    assert isinstance(controller, Selector)
    event = controller.select(5, evaluate_population(controller.collector, POINT, seed=controller.eval_seed))
    assert isinstance(event, SelectionRecord) and event.iteration == 5 and len(event.kept) == 2
    assert event.scalars == {"select/log_det": event.log_det, "select/restored": 0.0}
    with pytest.raises(ValueError, match="eval_steps"):
        MetaController(
            controller.z_actor, controller.vae, controller.collector, controller.ppo, num_keep=2, interval=3,
            eval_steps=0,
        )  # fmt: skip
    controller.collector.shutdown()


def test_elitist_selection_brings_back_the_kept_agents_that_training_made_worse():
    controller = build(num_keep=2, theta=0.9, elitist=True)
    controller.initialize()
    first = controller.select_and_mutate(iteration=3)
    population, critics = controller.collector.population, controller.ppo.critic_population
    snapshot = {
        i: (population.get_agent(i), critics.get_agent(i), controller.z[i].clone()) for i in first.kept
    }
    assert [k.slot for k in controller.kept] == first.kept
    assert [k.ret for k in controller.kept] == [first.returns[i] for i in first.kept]
    # "training" moves every agent, and the evaluation now finds each of them far worse than before
    for i in range(N):
        population.set_agent(i, population.get_agent(i).apply(lambda p: p + 0.5 * torch.randn_like(p)))
    controller.collector.update_policy_weights_()
    rollout, _ = controller.evaluate()
    rollout["next", "reward"] = rollout["next", "reward"] - 100.0
    second = controller.select_and_mutate(iteration=6, rollout=rollout)

    assert second.kept == [] and len(second.restored) == 2 and len(second.mutated) == N - 2
    # each back in its own slot: the one whose evaluation start it was measured on
    assert all(origin == slot for slot, (_, origin) in second.restored.items())
    assert sorted(origin for _, origin in second.restored.values()) == first.kept
    assert sorted(second.elite_returns) == sorted(first.returns[i] for i in first.kept)
    for slot, (iteration, origin) in second.restored.items():
        actor, critic, z = snapshot[origin]
        assert iteration == 3
        torch.testing.assert_close(population.get_agent(slot), actor)
        torch.testing.assert_close(critics.get_agent(slot), critic)
        torch.testing.assert_close(controller.z[slot], z)
    assert second.scalars["select/restored"] == 2.0
    # they stay the candidates with what was measured of them then, and survive a checkpoint
    assert sorted(k.ret for k in controller.kept) == sorted(second.elite_returns)
    other = build(seed=1, elitist=True)
    other.load_state_dict(controller.state_dict())
    assert [(k.iteration, k.slot, k.ret) for k in other.kept] == [
        (k.iteration, k.slot, k.ret) for k in controller.kept
    ]
    torch.testing.assert_close(other.kept[0].actor, controller.kept[0].actor)
    assert other.events[-1].restored == second.restored
    controller.collector.shutdown()
    other.collector.shutdown()


def test_recall_brings_back_kept_agents_and_mutates_no_one():
    controller = build(num_keep=2, theta=0.9, elitist=True)
    controller.initialize()
    first = controller.select_and_mutate(iteration=3)
    population = controller.collector.population
    kept_then = {i: population.get_agent(i) for i in first.kept}
    for i in range(N):  # "training" moves every agent
        population.set_agent(i, population.get_agent(i).apply(lambda p: p + 0.5 * torch.randn_like(p)))
    controller.collector.update_policy_weights_()
    before = {i: population.get_agent(i) for i in range(N)}
    codes = controller.z.clone()
    rollout, _ = controller.evaluate()
    rollout["next", "reward"] = rollout["next", "reward"] - 100.0  # each far worse than when it was kept

    class _Evaluation:
        route_classes = None

    _Evaluation.rollout = rollout
    event = controller.recall(6, _Evaluation())

    assert event.mutated == [] and event.new_z == {} and event.kept == []
    assert sorted(origin for _, origin in event.restored.values()) == first.kept
    for slot in range(N):  # the recalled agents as they were kept, every other slot as training left it
        expected = kept_then[event.restored[slot][1]] if slot in event.restored else before[slot]
        torch.testing.assert_close(population.get_agent(slot), expected)
        if slot not in event.restored:
            torch.testing.assert_close(controller.z[slot], codes[slot])
    with pytest.raises(ValueError, match="recall: needs elitist=True"):
        build().recall(6, _Evaluation())
    controller.collector.shutdown()


def test_plain_selection_keeps_no_earlier_agents():
    controller = build(num_keep=2)
    controller.initialize()
    controller.select_and_mutate(iteration=3)
    event = controller.select_and_mutate(iteration=6)
    assert controller.kept == [] and event.restored == {} and event.elite_returns == []
    assert len(event.kept) == 2 and len(event.mutated) == N - 2
    controller.collector.shutdown()


def test_a_selection_holds_the_kept_agents_to_their_episodes_and_releases_the_mutated():
    controller = build(num_keep=2, hold_coef=1.0)
    controller.initialize()
    rollout, _ = controller.evaluate()
    event = controller.select_and_mutate(iteration=3, rollout=rollout)
    hold = controller.hold
    assert (hold.since >= 0).nonzero().flatten().tolist() == event.kept
    assert all(hold.since[i] == 3 for i in event.kept) and all(hold.since[i] == -1 for i in event.mutated)
    for i in event.kept:
        valid = rollout[i, 0]["collector", "mask"]
        torch.testing.assert_close(hold.anchor_of(i)["episode"]["action"], rollout[i, 0]["action"][valid])
    controller.set_iteration(4)
    assert hold.iteration == 4 and (hold.weights()[event.kept] > 0).all()
    # the next selection releases those it mutates
    second = controller.select_and_mutate(iteration=6)
    assert all(hold.since[i] == -1 for i in second.mutated)
    assert all(hold.since[i] == 6 for i in second.kept)
    controller.collector.shutdown()


def test_observe_holds_agents_at_the_goal_but_not_on_a_selections_own_evaluation():
    from types import SimpleNamespace

    controller = build(num_keep=2, hold_coef=1.0, hold_success=True)
    controller.initialize()
    rollout, _ = controller.evaluate()
    reached = torch.tensor([False, True, False, True])
    controller.observe(5, SimpleNamespace(rollout=rollout, reached_goal=reached))
    assert controller.hold.since.tolist() == [-1, 5, -1, 5]
    event = controller.select_and_mutate(iteration=6, rollout=rollout)
    anchored = controller.hold.since.clone()
    controller.observe(6, SimpleNamespace(rollout=rollout, reached_goal=torch.ones(N, dtype=torch.bool)))
    assert controller.hold.since.tolist() == anchored.tolist()  # the agents changed since that evaluation
    assert all(anchored[i] == -1 for i in event.mutated)
    without = build(num_keep=2, hold_coef=1.0, hold_success=False)
    without.initialize()
    without.observe(5, SimpleNamespace(rollout=rollout, reached_goal=reached))
    assert without.hold.since.tolist() == [-1] * N
    controller.collector.shutdown()
    without.collector.shutdown()


@pytest.mark.parametrize("first_episode", [False, True])
def test_at_the_goal_by_the_same_route_an_agent_keeps_its_first_episode_if_asked(first_episode):
    from types import SimpleNamespace

    controller = build(num_keep=2, hold_coef=1.0, hold_success=True, hold_first_episode=first_episode)
    controller.initialize()
    first, _ = controller.evaluate()
    later = first.clone()
    later["action"] = later["action"] * 0.5  # the agents drifted since: other actions, the same routes
    at_goal = torch.tensor([True, True, False, False])
    routes = torch.tensor([1, 2, 0, 0])
    controller.observe(5, SimpleNamespace(rollout=first, reached_goal=at_goal, route_classes=routes))
    assert [controller.hold.label_of(i) for i in range(N)] == [1, 2, None, None]
    # agent 0 still at the goal by route 1; agent 1 now by another route
    controller.observe(
        10, SimpleNamespace(rollout=later, reached_goal=at_goal, route_classes=torch.tensor([1, 0, 0, 0]))
    )
    hold = controller.hold
    assert hold.since.tolist() == [10, 10, -1, -1]  # both held at full weight again
    assert [hold.label_of(i) for i in range(N)] == [1, 0, None, None]
    valid = first[0, 0]["collector", "mask"]
    kept = first if first_episode else later  # agent 0: its first episode, or the drifted one
    torch.testing.assert_close(hold.anchor_of(0)["episode"]["action"], kept[0, 0]["action"][valid])
    torch.testing.assert_close(hold.anchor_of(1)["episode"]["action"], later[1, 0]["action"][valid])
    # the labels survive a checkpoint
    other = build(seed=1, hold_coef=1.0, hold_success=True, hold_first_episode=first_episode)
    other.load_state_dict(controller.state_dict())
    assert [other.hold.label_of(i) for i in range(N)] == [1, 0, None, None]
    controller.collector.shutdown()
    other.collector.shutdown()


def test_a_returning_elite_comes_back_with_its_own_anchor_and_the_hold_survives_a_checkpoint():
    controller = build(num_keep=2, theta=0.9, elitist=True, hold_coef=1.0)
    controller.initialize()
    first = controller.select_and_mutate(iteration=3)
    anchors = {i: controller.hold.anchor_of(i)["episode"] for i in first.kept}
    population = controller.collector.population
    for i in range(N):
        population.set_agent(i, population.get_agent(i).apply(lambda p: p + 0.5 * torch.randn_like(p)))
    controller.collector.update_policy_weights_()
    rollout, _ = controller.evaluate()
    rollout["next", "reward"] = rollout["next", "reward"] - 100.0
    second = controller.select_and_mutate(iteration=6, rollout=rollout)
    assert len(second.restored) == 2
    for slot, (_, origin) in second.restored.items():
        torch.testing.assert_close(controller.hold.anchor_of(slot)["episode"], anchors[origin])
        assert controller.hold.since[slot] == 6  # held afresh from its return
    other = build(seed=1, elitist=True, hold_coef=1.0)
    other.load_state_dict(controller.state_dict())
    assert other.hold.since.tolist() == controller.hold.since.tolist()
    torch.testing.assert_close(other.hold.actions, controller.hold.actions)
    controller.collector.shutdown()
    other.collector.shutdown()


def test_without_hold_kept_a_selection_anchors_no_one_and_kept_agents_keep_their_hold():
    from types import SimpleNamespace

    controller = build(num_keep=2, hold_coef=1.0, hold_success=True, hold_kept=False)
    controller.initialize()
    rollout, _ = controller.evaluate()
    controller.observe(2, SimpleNamespace(rollout=rollout, reached_goal=torch.ones(N, dtype=torch.bool)))
    event = controller.select_and_mutate(iteration=3, rollout=rollout)
    since = controller.hold.since.tolist()
    assert all(since[i] == 2 for i in event.kept)  # held since the evaluation, not re-anchored at 3
    assert all(since[i] == -1 for i in event.mutated)
    fresh = build(num_keep=2, hold_coef=1.0, hold_kept=False)
    fresh.initialize()
    fresh.select_and_mutate(iteration=3)
    assert fresh.hold.since.tolist() == [-1] * N
    controller.collector.shutdown()
    fresh.collector.shutdown()


def test_top_return_selection_keeps_the_best_returns_whatever_their_trajectories():
    controller = build(num_keep=2, selection="top_return")
    controller.initialize()
    controller.assign(1, controller.z[0].clone())  # agents 0 and 1 behave identically
    event = controller.select_and_mutate(iteration=3)
    best = torch.tensor(event.returns).argsort(descending=True, stable=True)[:2].sort().values.tolist()
    assert event.kept == best and len(event.mutated) == N - 2
    assert event.log_det != event.log_det, "no DPP, no log det (NaN)"
    controller.collector.shutdown()


def test_random_selection_draws_apart_from_the_codes_and_repeats_after_a_checkpoint():
    picks = {}
    for selection in ("dpp", "random"):
        controller = build(num_keep=2, selection=selection)
        controller.initialize()
        event = controller.select_and_mutate(iteration=3)
        state = controller.state_dict()
        after = [controller.select_and_mutate(iteration=6).kept for _ in range(3)]
        controller.load_state_dict(state)
        assert [controller.select_and_mutate(iteration=6).kept for _ in range(3)] == after, selection
        picks[selection] = (event.mutated, event.new_z, after)
        controller.collector.shutdown()
    # the mutated agents differ, but their new codes are the same draws as the DPP run's
    assert list(picks["random"][1].values()) == list(picks["dpp"][1].values())
    draws = [sorted(choose_kept("random", torch.zeros(6), torch.eye(6), 3, 0.5, torch.Generator().manual_seed(s))[0]) for s in range(20)]  # fmt: skip
    assert len({tuple(d) for d in draws}) > 5, "uniform draws, not one fixed set"
    with pytest.raises(
        ValueError, match=r"selection must be one of \['dpp', 'top_return', 'random'\], got 'best'"
    ):
        build(selection="best")


def test_keep_successful_keeps_every_agent_at_the_goal_and_mutates_only_the_others():
    controller = build(num_keep=1, selection="top_return", keep_successful=True)
    controller.initialize()
    rollout, returns = controller.evaluate()
    best = int(returns.argmax())
    at_goal = torch.zeros(N, dtype=torch.bool)
    others = [i for i in range(N) if i != best]
    at_goal[others[:2]] = True  # two agents the rule does not choose are at the goal
    before = {i: controller.collector.population.get_agent(i).clone() for i in range(N)}
    event = controller.select_and_mutate(iteration=3, rollout=rollout, reached_goal=at_goal)
    assert event.protected == others[:2]
    assert event.kept == sorted([best, *others[:2]]) and event.mutated == others[2:]
    for i in event.kept:
        torch.testing.assert_close(controller.collector.population.get_agent(i), before[i])
    # without it (the paper's), the same evaluation keeps the K chosen alone
    plain = build(num_keep=1, selection="top_return")
    plain.initialize()
    event = plain.select_and_mutate(iteration=3, rollout=rollout, reached_goal=at_goal)
    assert event.protected == [] and event.kept == [best] and len(event.mutated) == N - 1
    # the recipes' call: an Evaluation carries the flags
    evaluation = SimpleNamespace(rollout=rollout, route_classes=None, reached_goal=at_goal)
    assert controller.select(6, evaluation).protected == others[:2]
    # a selection without the success flags (a task with no success test) keeps the K alone
    assert controller.select_and_mutate(iteration=6, rollout=rollout).protected == []
    with pytest.raises(ValueError, match=r"reached_goal: needs one flag per agent \(4\), got shape \(3,\)"):
        controller.select_and_mutate(
            iteration=9, rollout=rollout, reached_goal=torch.ones(3, dtype=torch.bool)
        )
    with pytest.raises(ValueError, match="keep_successful must be a bool, got 1"):
        build(keep_successful=1)
    controller.collector.shutdown()
    plain.collector.shutdown()


def test_keep_successful_leaves_returning_elites_only_the_slots_short_of_the_goal():
    controller = build(num_keep=2, theta=0.9, elitist=True, keep_successful=True)
    controller.initialize()
    first = controller.select_and_mutate(iteration=3)
    population = controller.collector.population
    for i in range(N):  # "training" moves every agent, and each is now far worse than when it was kept
        population.set_agent(i, population.get_agent(i).apply(lambda p: p + 0.5 * torch.randn_like(p)))
    controller.collector.update_policy_weights_()
    rollout, _ = controller.evaluate()
    rollout["next", "reward"] = rollout["next", "reward"] - 100.0
    at_goal = torch.tensor([True, True, True, False])  # yet three are at the goal
    second = controller.select_and_mutate(iteration=6, rollout=rollout, reached_goal=at_goal)
    # both earlier kept agents are chosen, but only one slot is short of the goal: one comes back, in slot 3
    assert second.kept == [0, 1, 2] and second.protected == [0, 1, 2]
    assert list(second.restored) == [3] and second.mutated == []
    assert second.restored[3][1] in first.kept
    controller.collector.shutdown()
