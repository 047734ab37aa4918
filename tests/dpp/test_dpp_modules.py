"""DPPSelect and DPPSubsample, checked the way TorchRL checks its transforms: no env, in a replay buffer,
composed, with a model, and refused inside an env."""

from __future__ import annotations

import importlib.util
import warnings

import pytest
import torch
from helpers import ROOT
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, ExcludeTransform, Transform, TransformedEnv
from torchrl.testing.mocking_classes import ContinuousActionVecMockEnv

from torchrl_htse._keys import DPP_ORDER, DPP_SELECTED, EMBEDDING, QUALITY
from torchrl_htse.dpp import DPPSelect, DPPSubsample, select

EXAMPLE = ROOT / "examples" / "dpp_replay_buffer.py"


def candidates(n: int = 12, d: int = 4, *, seed: int = 0, batch: tuple[int, ...] = ()) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            EMBEDDING: torch.randn(*batch, n, d, generator=g),
            QUALITY: torch.randn(*batch, n, generator=g),
            "id": torch.arange(n).expand(*batch, n).clone(),
        },
        batch_size=[*batch, n],
    )


class Embed(Transform):
    """A stand-in for an embedding model: observation -> embedding (drops the last feature)."""

    def __init__(self) -> None:
        super().__init__(in_keys=["observation"], out_keys=[EMBEDDING])

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        return observation[..., :-1]


# --------------------------------------------------------------------------------------------------
# DPPSelect


def test_dpp_select_marks_the_selection_of_select() -> None:
    td = candidates()
    out = DPPSelect(k=5)(td)
    assert out is td
    expected = select(td[QUALITY], td[EMBEDDING], 5).index
    assert td[DPP_SELECTED].dtype == torch.bool and td[DPP_SELECTED].shape == (12,)
    assert td[DPP_ORDER].dtype == torch.long and td[DPP_ORDER].shape == (12,)
    assert td[DPP_SELECTED].sum() == 5
    assert td[DPP_ORDER][expected].tolist() == [0, 1, 2, 3, 4]
    assert (td[DPP_ORDER][~td[DPP_SELECTED]] == -1).all()
    assert sorted(td["id"][td[DPP_SELECTED]].tolist()) == sorted(expected.tolist())


def test_dpp_select_uses_the_paper_defaults_and_passes_its_options() -> None:
    td = candidates(seed=1)
    module = DPPSelect(k=4, theta=0.9, quality_scale="minmax")
    expected = select(td[QUALITY], td[EMBEDDING], 4, 0.9, quality_scale="minmax").index
    assert module(td)[DPP_ORDER][expected].tolist() == [0, 1, 2, 3]
    assert DPPSelect(k=4).theta == 0.5
    assert module.in_keys == [EMBEDDING, QUALITY] and module.out_keys == [DPP_SELECTED, DPP_ORDER]


def test_dpp_select_with_other_and_nested_keys() -> None:
    td = candidates(seed=2)
    renamed = TensorDict(
        {("agent", "z"): td[EMBEDDING], ("agent", "return"): td[QUALITY].unsqueeze(-1)}, batch_size=[12]
    )
    module = DPPSelect(3, in_keys=(("agent", "z"), ("agent", "return")), out_keys=("keep", ("sel", "order")))
    module(renamed)
    DPPSelect(3)(td)
    assert torch.equal(renamed["keep"], td[DPP_SELECTED])
    assert torch.equal(renamed["sel", "order"], td[DPP_ORDER])
    assert module.in_keys == [("agent", "z"), ("agent", "return")]


def test_dpp_select_batched_leading_dims_select_per_set() -> None:
    td = candidates(8, 3, seed=3, batch=(2, 3))
    DPPSelect(k=3)(td)
    assert td[DPP_SELECTED].shape == (2, 3, 8)
    assert (td[DPP_SELECTED].sum(-1) == 3).all()
    for b in range(2):
        for c in range(3):
            single = candidates(8, 3, seed=3, batch=(2, 3))[b, c]
            DPPSelect(k=3)(single)
            assert torch.equal(td[DPP_ORDER][b, c], single[DPP_ORDER])


def test_dpp_select_flattens_embeddings_with_several_dims() -> None:
    td = candidates(10, 12, seed=4)
    images = TensorDict({EMBEDDING: td[EMBEDDING].reshape(10, 2, 2, 3), QUALITY: td[QUALITY]}, [10])
    assert torch.equal(DPPSelect(4)(images)[DPP_ORDER], DPPSelect(4)(td)[DPP_ORDER])


def test_dpp_select_composes_behind_an_embedding_model() -> None:
    torch.manual_seed(0)
    model = TensorDictSequential(
        TensorDictModule(torch.nn.Linear(6, 3), in_keys=["observation"], out_keys=[EMBEDDING]),
        DPPSelect(k=4),
    )
    td = TensorDict(observation=torch.randn(10, 6), quality=torch.randn(10), batch_size=[10])
    out = model(td)
    assert out[DPP_SELECTED].sum() == 4
    assert not out[EMBEDDING].detach().isnan().any()
    survivors = out[out[DPP_SELECTED]]
    assert survivors.batch_size == (4,)
    assert (survivors[DPP_ORDER].sort().values == torch.arange(4)).all()


@pytest.mark.parametrize(
    ("make", "error", "match"),
    [
        (lambda: DPPSelect(0), ValueError, r"k must be an integer in \[1, inf\)"),
        (lambda: DPPSelect(2.5), ValueError, r"k must be an integer"),
        (lambda: DPPSelect(2, theta=1.0), ValueError, r"theta must be a float in \[0, 1\)"),
        (lambda: DPPSelect(2, in_keys=("embedding",)), ValueError, r"in_keys must hold 2 keys"),
        (lambda: DPPSelect(2, out_keys=("a", "b", "c")), ValueError, r"out_keys must hold 2 keys"),
        (lambda: DPPSelect(2, quality_scale="rank"), ValueError, r"quality_scale must be one of"),
        (lambda: DPPSelect(2, eps=-1.0), ValueError, r"eps must be"),
        (lambda: DPPSubsample(0), ValueError, r"k must be an integer in \[1, inf\)"),
        (lambda: DPPSubsample(2, theta=-0.5), ValueError, r"theta must be"),
        (lambda: DPPSubsample(2, in_keys=("a", "b", "c")), ValueError, r"in_keys must hold 2 keys"),
    ],
)
def test_bad_options_fail_at_construction(make, error: type[Exception], match: str) -> None:
    with pytest.raises(error, match=match):
        make()


@pytest.mark.parametrize("module", [DPPSelect(3), DPPSubsample(3)], ids=["select", "subsample"])
def test_bad_tensordicts_fail_with_a_clear_message(module) -> None:
    with pytest.raises(ValueError, match=r"k must be an integer in \[1, 2\]"):
        module(candidates(2))
    with pytest.raises(KeyError, match="'quality' not found"):
        module(candidates().exclude(QUALITY))
    with pytest.raises(ValueError, match="at least one batch dim"):
        module(TensorDict(embedding=torch.randn(5, 2), quality=torch.randn(5)))
    with pytest.raises(ValueError, match="one scalar per candidate"):
        module(TensorDict(embedding=torch.randn(5, 2), quality=torch.randn(5, 2), batch_size=[5]))
    with pytest.raises(ValueError, match="one vector per candidate"):
        module(TensorDict(embedding=torch.randn(5), quality=torch.randn(5), batch_size=[5]))
    with pytest.raises(ValueError, match="quality must be finite"):
        module(
            TensorDict(embedding=torch.randn(5, 2), quality=torch.full((5,), float("nan")), batch_size=[5])
        )


@pytest.mark.parametrize("module", [DPPSelect(3), DPPSubsample(3)], ids=["select", "subsample"])
@pytest.mark.parametrize("batch", [[0], [2, 0]])
def test_an_empty_tensordict_fails_saying_there_are_no_candidates(module, batch) -> None:
    empty = TensorDict(embedding=torch.zeros(*batch, 4), quality=torch.zeros(*batch), batch_size=batch)
    with pytest.raises(ValueError, match=r"holds no candidates .*: k must be in \[1, N\] .* got k = 3"):
        module(empty)
    with pytest.raises(ValueError, match=r"holds no candidates"):
        module(TensorDict({}, batch_size=batch))  # no entries either: the count is what is wrong


# --------------------------------------------------------------------------------------------------
# DPPSubsample: no env, in a replay buffer, composed, refused in an env


def test_dpp_subsample_without_env_keeps_the_selection_in_pick_order() -> None:
    td = candidates(seed=5)
    td["next", "reward"] = torch.randn(12, 1)
    out = DPPSubsample(k=5)(td.clone())
    expected = select(td[QUALITY], td[EMBEDDING], 5).index
    assert out.batch_size == (5,)
    assert out["id"].tolist() == expected.tolist()
    assert torch.equal(out["next", "reward"], td["next", "reward"][expected])


def test_dpp_subsample_batched_sets() -> None:
    td = candidates(9, 3, seed=6, batch=(4,))
    out = DPPSubsample(k=3)(td)
    assert out.batch_size == (4, 3)
    for b in range(4):
        assert out["id"][b].tolist() == select(td[QUALITY][b], td[EMBEDDING][b], 3).index.tolist()


def test_dpp_subsample_drops_exact_duplicates_first() -> None:
    td = candidates(6, 6, seed=7)
    with_copies = td[torch.tensor([0, 1, 2, 3, 4, 5] * 4)]  # what sampling with replacement gives
    out = DPPSubsample(k=6, theta=0.9)(with_copies)
    assert sorted(out["id"].tolist()) == [0, 1, 2, 3, 4, 5]


def test_dpp_subsample_in_a_replay_buffer() -> None:
    torch.manual_seed(0)
    data = candidates(200, 32, seed=8)  # d >= k: the greedy fills every slot, copies gain nothing
    rb = ReplayBuffer(storage=LazyTensorStorage(200), batch_size=64)
    rb.extend(data)
    rb.append_transform(DPPSubsample(k=16))
    for _ in range(3):
        batch = rb.sample()
        assert batch.batch_size == (16,)
        assert len(set(batch["id"].tolist())) == 16
        torch.testing.assert_close(batch[EMBEDDING], data[EMBEDDING][batch["id"]])


def test_dpp_subsample_on_writing_with_invert() -> None:
    rb = ReplayBuffer(storage=LazyTensorStorage(100), batch_size=4)
    rb.append_transform(DPPSubsample(k=8), invert=True)
    incoming = candidates(50, 8, seed=9)
    rb.extend(incoming)
    assert len(rb) == 8
    expected = select(incoming[QUALITY], incoming[EMBEDDING], 8).index
    assert sorted(rb[:]["id"].tolist()) == sorted(expected.tolist())
    rb.extend(candidates(50, 8, seed=10))
    assert len(rb) == 16
    assert rb.sample().batch_size == (4,)  # reading is untouched


def test_dpp_subsample_composed_with_other_transforms() -> None:
    td = TensorDict(observation=torch.randn(30, 4), quality=torch.randn(30), batch_size=[30])
    pipeline = Compose(Embed(), DPPSubsample(k=6), ExcludeTransform(EMBEDDING))
    out = pipeline(td.clone())
    assert out.batch_size == (6,)
    assert EMBEDDING not in out.keys()
    expected = select(td[QUALITY], td["observation"][:, :-1], 6).index
    torch.testing.assert_close(out["observation"], td["observation"][expected])

    rb = ReplayBuffer(storage=LazyTensorStorage(30), batch_size=20)
    rb.extend(td)
    rb.append_transform(Embed())
    rb.append_transform(DPPSubsample(k=6))
    assert rb.sample().batch_size == (6,)


def test_dpp_subsample_on_env_data_in_a_replay_buffer() -> None:
    torch.manual_seed(1)
    env = ContinuousActionVecMockEnv()
    rollout = env.rollout(40)
    rb = ReplayBuffer(storage=LazyTensorStorage(100), batch_size=32)
    rb.extend(rollout)
    rb.append_transform(DPPSubsample(k=8, in_keys=("observation", ("next", "reward"))))
    batch = rb.sample()
    assert batch.batch_size == (8,)
    assert set(batch.keys(True)) == set(rollout.keys(True))


def test_dpp_subsample_is_refused_inside_an_env() -> None:
    env = TransformedEnv(ContinuousActionVecMockEnv(), DPPSubsample(2, in_keys=("observation", "reward")))
    with pytest.raises(RuntimeError, match="changes the batch size"):
        env.reset()


# --------------------------------------------------------------------------------------------------
# the example outside HTSE


def test_replay_buffer_example_runs_and_trades_reward_for_coverage() -> None:
    spec = importlib.util.spec_from_file_location("dpp_replay_buffer", EXAMPLE)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    report = example.main(frames=400, batch_size=128, k=16, rounds=3, thetas=(0.0, 0.6), seed=0)
    random, top_k = report["random"], report["top-k"]
    diverse, balanced = report["dpp theta=0.0"], report["dpp theta=0.6"]
    assert diverse["coverage"] > max(random["coverage"], top_k["coverage"])
    assert balanced["mean_reward"] > random["mean_reward"]
    assert balanced["coverage"] > top_k["coverage"]


def test_dpp_modules_say_how_many_picks_were_diverse_and_warn_once():
    """3-d embeddings cannot give 32 diverse picks: the rest is filled by quality, and the user is told."""
    torch.manual_seed(0)
    td = TensorDict(embedding=torch.randn(64, 3), quality=torch.randn(64), batch_size=[64])
    for module in (DPPSelect(32), DPPSubsample(32)):
        with pytest.warns(UserWarning, match=r"only 3 of the 32 were chosen for diversity"):
            module(td.clone())
        assert int(module.num_greedy) == 3
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            module(td.clone())  # once per module
    wide = TensorDict(embedding=torch.randn(64, 40), quality=torch.randn(64), batch_size=[64])
    module = DPPSelect(32)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        module(wide)
    assert int(module.num_greedy) == 32
    with pytest.raises(TypeError):
        DPPSubsample(16, invert=True)  # invert is the replay buffer's option (append_transform), not ours
