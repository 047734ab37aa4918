"""PopulationPPO: the vectorised update equals N separate ClipPPOLoss learners, agents stay independent,
checkpoints resume identically, and bad input fails early."""

from __future__ import annotations

import copy
import dataclasses

import pytest
import torch
from helpers import collect_point_batch, make_critic, make_net
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.modules import ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_htse.collectors import PopulationCollector
from torchrl_htse.envs import POINT_LAYOUT, NavigationEnv, PointEnv
from torchrl_htse.modules import PopulationModule, make_population_actor, tanh_normal_kwargs
from torchrl_htse.population import PopulationPPO, rollout_returns

N, E, T = 3, 4, 32


def make_agents(num_agents: int = N, seed: int = 0):
    torch.manual_seed(seed)
    nets = [make_net() for _ in range(num_agents)]
    critics = [make_critic() for _ in range(num_agents)]
    actor = make_population_actor(nets, PointEnv(1).action_spec_unbatched)
    return actor, PopulationModule(critics), nets, critics


@pytest.fixture(scope="module")
def batch() -> TensorDict:
    """One collected POINT batch [N, E, T] (random initial policies)."""
    actor, _, _, _ = make_agents(seed=11)
    return collect_point_batch(actor, N, E, T)


def single_actor(net: TensorDictModule) -> ProbabilisticActor:
    spec = PointEnv(1).action_spec_unbatched
    return ProbabilisticActor(
        net, ["loc", "scale"], spec=spec, distribution_class=TanhNormal,
        distribution_kwargs=tanh_normal_kwargs(spec.space.low, spec.space.high), return_log_prob=True,
    )  # fmt: skip


# --- the update ----------------------------------------------------------------------------------
def reference_update(batch, nets, critics, *, seed, num_epochs, minibatch_size, lr, max_grad_norm):
    """N separate TorchRL PPO learners (one ClipPPOLoss + GAE + Adam each), same permutations."""
    losses, optims, flats = [], [], []
    for i in range(N):
        actor = single_actor(nets[i])
        loss = ClipPPOLoss(
            actor, critics[i], clip_epsilon=0.2, entropy_bonus=False, critic_coeff=0.5,
            loss_critic_type="l2", normalize_advantage=True,
        )  # fmt: skip
        data = batch[i].clone()
        with torch.no_grad():
            GAE(gamma=0.99, lmbda=0.95, value_network=critics[i], average_gae=False)(data)
        losses.append(loss)
        optims.append(torch.optim.Adam(loss.parameters(), lr=lr))
        flats.append(data.reshape(-1))
    generator = torch.Generator().manual_seed(seed)
    num = flats[0].batch_size[0]
    for _ in range(num_epochs):
        perm = torch.randperm(num, generator=generator)
        for idx in perm.split(minibatch_size):
            for i in range(N):
                out = losses[i](flats[i][idx])
                total = out["loss_objective"] + out["loss_critic"]
                optims[i].zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(list(losses[i].parameters()), max_grad_norm)
                optims[i].step()


def test_vectorised_update_equals_n_separate_clip_ppo_learners(batch):
    actor, critic, nets, critics = make_agents(seed=1)
    ref_nets, ref_critics = copy.deepcopy(nets), copy.deepcopy(critics)
    initial = actor.module[0].params.data.clone()
    kwargs = {"num_epochs": 2, "minibatch_size": 32, "lr": 1e-3, "max_grad_norm": 0.5}
    ppo = PopulationPPO(actor, critic, generator=torch.Generator().manual_seed(4), **kwargs)
    ppo.update(batch.clone())
    reference_update(batch, ref_nets, ref_critics, seed=4, **kwargs)
    assert (actor.module[0].params.data != initial).any()  # the update did something
    for i in range(N):
        actor_i = actor.module[0].get_agent(i)
        critic_i = critic.get_agent(i)
        torch.testing.assert_close(actor_i, TensorDict.from_module(ref_nets[i]).data, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(
            critic_i, TensorDict.from_module(ref_critics[i]).data, rtol=1e-4, atol=1e-5
        )


def test_changing_one_agents_data_changes_only_that_agent(batch):
    def train(data):
        actor, critic, _, _ = make_agents(seed=2)
        ppo = PopulationPPO(
            actor, critic, num_epochs=2, minibatch_size=32, generator=torch.Generator().manual_seed(0)
        )
        ppo.update(data)
        return actor.module[0].params.data.clone(), critic.params.data.clone()

    base = batch.clone()
    changed = batch.clone()
    changed["next", "reward"][1] = changed["next", "reward"][1] * -3.0 + 1.0
    (actor_a, critic_a), (actor_b, critic_b) = train(base), train(changed)
    for i in (0, 2):
        assert (actor_a[i] == actor_b[i]).all() and (critic_a[i] == critic_b[i]).all()
    assert (actor_a[1] != actor_b[1]).any() and (critic_a[1] != critic_b[1]).any()


def test_one_update_lowers_the_loss_on_a_fixed_batch(batch):
    actor, critic, _, _ = make_agents(seed=3)
    ppo = PopulationPPO(actor, critic, num_epochs=4, minibatch_size=64, lr=1e-3)
    data = batch.clone()
    with torch.no_grad():
        ppo.advantage_module(data)

    def loss_per_agent():
        with torch.no_grad():
            out = ppo.loss_module(data.reshape(N, -1))
        return (out["loss_objective"] + out["loss_critic"]).reshape(N, -1).mean(-1)

    before = loss_per_agent()
    ppo.update(data)
    after = loss_per_agent()
    assert (after < before).all(), (before, after)


def test_set_lr_changes_every_agents_step_size(batch):
    actor, critic, _, _ = make_agents(seed=3)
    ppo = PopulationPPO(actor, critic, num_epochs=1, minibatch_size=10**6, lr=1e-3)  # one gradient step
    assert ppo.lr == pytest.approx(1e-3)
    ppo.set_lr(2.5e-4)
    assert ppo.lr == 2.5e-4 and all(g["lr"] == 2.5e-4 for g in ppo.optimizer.param_groups)
    before = [p.detach().clone() for p in ppo.optimizer.param_groups[0]["params"]]
    ppo.update(batch.clone())
    steps = [
        (p.detach() - b).abs().max().item() for p, b in zip(ppo.optimizer.param_groups[0]["params"], before)
    ]
    assert (
        0 < max(steps) <= 2.5e-4 * 1.01
    )  # Adam moves each weight by at most about lr a step (one step here)
    with pytest.raises(ValueError, match="lr: expected a positive finite float"):
        ppo.set_lr(0.0)


def test_collected_log_probs_are_the_ones_the_loss_recomputes_at_saturation():
    """Full-speed policies saturate tanh in float32: the ratio must still start at exactly 1."""
    actor, critic, nets, _ = make_agents(seed=5)
    with torch.no_grad():
        for i in range(N):
            last = nets[i].module[2]
            last.bias[:2] = 9.0  # loc at its bound
            last.bias[2:] = 3.0  # and wide: a good share of samples beyond atanh(1 - 1e-6) = 7.25
    actor = make_population_actor(nets, PointEnv(1).action_spec_unbatched)
    data = collect_point_batch(actor, N, E, T)
    assert (data["action"].abs() > 0.99999).float().mean() > 0.1, "the batch must saturate"
    ppo = PopulationPPO(actor, critic, num_epochs=1, minibatch_size=64)
    with torch.no_grad():
        replayed = ppo.loss_module.actor_network.get_dist(data.select("observation")).log_prob(data["action"])
    torch.testing.assert_close(replayed, data["action_log_prob"], rtol=0, atol=1e-5)
    stats = ppo.update(data.clone())
    assert (stats["kl"] < 0.1).all(), stats["kl"]


def test_statistics_are_per_agent_and_finite(batch):
    actor, critic, _, _ = make_agents(seed=4)
    ppo = PopulationPPO(actor, critic, num_epochs=1, minibatch_size=64, entropy_coeff=0.01)
    stats = ppo.update(batch.clone())
    assert stats.batch_size == (N,)
    expected = {
        "return", "reward", "loss_objective", "loss_critic", "loss_entropy", "grad_norm",
        "kl", "clip_fraction", "entropy", "explained_variance",
    }  # fmt: skip
    assert set(stats.keys()) == expected
    for key in expected - {"return"}:
        assert torch.isfinite(stats[key]).all(), key
    assert (stats["kl"] >= 0).all() and ((stats["clip_fraction"] >= 0) & (stats["clip_fraction"] <= 1)).all()
    torch.testing.assert_close(stats["reward"], batch["next", "reward"].reshape(N, -1).mean(-1))
    assert ppo.num_updates == 1


def test_reset_agent_resets_its_critic_and_optimiser_state_only(batch):
    actor, critic, _, _ = make_agents(seed=5)
    ppo = PopulationPPO(actor, critic, num_epochs=1, minibatch_size=64)
    ppo.update(batch.clone())
    actor_before, critic_before = actor.module[0].params.data.clone(), critic.params.data.clone()
    new_actor = make_net()
    ppo.reset_agent(1, actor=new_actor)
    for p in ppo.optimizer.state:
        assert ppo.optimizer.agent_steps(p)[1] == 0 and (ppo.optimizer.agent_steps(p)[[0, 2]] > 0).all()
        assert (ppo.optimizer.state[p]["exp_avg"][1] == 0).all()
    torch.testing.assert_close(actor.module[0].get_agent(1), TensorDict.from_module(new_actor).data)
    assert (critic.params.data[1] != critic_before[1]).any()
    for i in (0, 2):
        assert (actor.module[0].params.data[i] == actor_before[i]).all()
        assert (critic.params.data[i] == critic_before[i]).all()


def test_checkpoint_round_trip_resumes_identically(batch):
    actor, critic, _, _ = make_agents(seed=6)
    ppo = PopulationPPO(actor, critic, num_epochs=1, minibatch_size=64)
    ppo.update(batch.clone())
    checkpoint = copy.deepcopy({"ppo": ppo.state_dict(), "optimizer": ppo.optimizer.state_dict()})
    actor2, critic2, _, _ = make_agents(seed=7)  # other initial weights, fresh optimiser
    resumed = PopulationPPO(actor2, critic2, num_epochs=1, minibatch_size=64)
    resumed.load_state_dict(checkpoint["ppo"])
    resumed.optimizer.load_state_dict(checkpoint["optimizer"])
    for model in (ppo, resumed):
        model.generator = torch.Generator().manual_seed(0)
        model.update(batch.clone())
    torch.testing.assert_close(actor2.module[0].params.data, actor.module[0].params.data)
    torch.testing.assert_close(critic2.params.data, critic.params.data)


def test_bad_input_fails_early(batch):
    actor, critic, _, _ = make_agents()
    ppo = PopulationPPO(actor, critic)
    with pytest.raises(ValueError, match=r"N = 3"):
        ppo.update(batch[:2].clone())
    with pytest.raises(ValueError, match="action_log_prob"):
        ppo.update(batch.exclude("action_log_prob"))
    padded = batch.clone()
    padded["collector", "mask"] = torch.ones(padded.batch_size, dtype=torch.bool)
    padded["collector", "mask"][:, :, -1] = False
    with pytest.raises(ValueError, match="split_trajs"):
        ppo.update(padded)
    with pytest.raises(ValueError, match="critic"):
        PopulationPPO(actor, PopulationModule([make_critic() for _ in range(N + 1)]))
    with pytest.raises(ValueError, match="minibatch_size"):
        PopulationPPO(actor, critic, minibatch_size=0)
    with pytest.raises(ValueError, match="actor"):
        PopulationPPO(make_net(), critic)


def test_extra_loss_that_is_not_a_scalar_fails_early(batch):
    actor, critic, _, _ = make_agents()
    ppo = PopulationPPO(actor, critic, num_epochs=1, extra_loss=lambda td: torch.zeros(3))
    with pytest.raises(ValueError, match="extra_loss"):
        ppo.update(batch.clone())
    with pytest.raises(ValueError, match="extra_loss"):
        PopulationPPO(actor, critic, extra_loss=3.0)
    clash = PopulationPPO(
        actor, critic, num_epochs=1, extra_loss=lambda td: TensorDict(loss_critic=torch.zeros(()))
    )
    with pytest.raises(ValueError, match="loss_critic"):
        clash.update(batch.clone())


# --- learning ------------------------------------------------------------------------------------
def open_point_env(num_envs, seed=0) -> TransformedEnv:
    """POINT without its wall and with 100-step episodes: a task PPO solves in a small budget."""
    layout = dataclasses.replace(POINT_LAYOUT, name="point_open", walls=(), max_steps=100)
    torch.set_num_threads(1)
    return TransformedEnv(NavigationEnv(layout, num_envs, seed=seed), RewardSum())


@pytest.mark.slow
def test_population_learns_open_point():
    """Every agent learns to reach the goal of wall-less POINT within 25 iterations (~160k frames)."""
    num_agents, envs, steps = 4, 16, 100
    torch.manual_seed(0)
    actor, critic, _, _ = make_agents(num_agents, seed=0)
    ppo = PopulationPPO(actor, critic, num_epochs=10, minibatch_size=128, lr=1e-3)
    collector = PopulationCollector(
        open_point_env((num_agents, envs)), actor, frames_per_batch=num_agents * envs * steps,
        total_frames=num_agents * envs * steps * 25, eval_env=open_point_env((num_agents, 1), seed=1),
    )  # fmt: skip

    def evaluate():
        rollout = collector.evaluate(seed=0)
        mask = rollout["collector", "mask"]
        returns = rollout_returns(rollout).squeeze(-1)
        reached = (rollout["next", "terminated"].squeeze(-1) & mask).any(-1).squeeze(-1)
        return returns, reached

    first_returns, _ = evaluate()
    history = []
    for data in collector:
        history.append(ppo.update(data)["return"])
        collector.update_policy_weights_()
    returns, reached = evaluate()
    collector.shutdown()
    assert reached.all(), returns
    assert (returns > 0.5 * first_returns).all(), (first_returns, returns)  # rewards are negative
    assert (history[-1] > 0.5 * history[0]).all(), (history[0], history[-1])


def test_one_non_finite_error_for_every_layer():
    import torchrl_htse._validation as validation
    from torchrl_htse.modules import TrajectoryEncoder
    from torchrl_htse.population import NonFiniteError

    assert NonFiniteError is validation.NonFiniteError
    with pytest.raises(
        NonFiniteError, match="observation holds NaN"
    ):  # a module's input, caught as the learner's
        TrajectoryEncoder(observation_dim=2, hidden_size=4).encode(torch.full((1, 3, 2), float("nan")))
