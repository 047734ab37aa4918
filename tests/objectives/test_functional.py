"""The loss terms as tensor functions: trajectory distance, the contrastive term (Eq. 3), behaviour
cloning, KL and reconstruction."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_htse.objectives import (
    _functional,
    behavior_cloning_loss,
    gaussian_reconstruction_loss,
    kl_to_standard_normal,
    trajectory_contrastive_loss,
    trajectory_distance,
)

# pytest-xdist (make test): in the group of test_embedding_loss.py, as before the split
pytestmark = pytest.mark.xdist_group("objectives")

Z_DIM = 8


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def test_trajectory_distance_hand_computed():
    a = torch.tensor([[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
    b = torch.tensor([[3.0, 4.0], [1.0, 1.0], [2.0, -2.0]])
    assert trajectory_distance(a, b).item() == pytest.approx(5.0 + 0.0 + 2.0)
    assert trajectory_distance(b, a).item() == pytest.approx(7.0)
    assert trajectory_distance(a, a).item() == 0.0


def test_trajectory_distance_broadcasts_leading_dimensions():
    a, b = torch.randn(4, 1, 9, 2), torch.randn(1, 3, 9, 2)
    d = trajectory_distance(a, b)
    assert d.shape == (4, 3)
    assert d[2, 1].item() == pytest.approx(trajectory_distance(a[2, 0], b[0, 1]).item(), rel=1e-5)


def test_trajectory_distance_pairwise_matches_broadcasting(monkeypatch):
    a, b = torch.randn(5, 13, 2), torch.randn(7, 13, 2)
    expected = trajectory_distance(a[:, None], b[None])
    pairwise = trajectory_distance(a, b, pairwise=True)
    assert pairwise.shape == (5, 7)
    torch.testing.assert_close(pairwise, expected)
    # Chunked over time when N * M * T is large: same values.
    monkeypatch.setattr(_functional, "_PAIRWISE_CHUNK_ELEMENTS", 5 * 7 * 3)
    torch.testing.assert_close(trajectory_distance(a, b, pairwise=True), expected)
    # Within one batch: symmetric with an exactly zero diagonal.
    d = trajectory_distance(a, a, pairwise=True)
    torch.testing.assert_close(d, d.T)
    assert (d.diagonal() == 0).all()


def test_trajectory_distance_bad_input():
    with pytest.raises(ValueError, match="b has T=5 time steps but a has T=4"):
        trajectory_distance(torch.randn(4, 2), torch.randn(5, 2))
    with pytest.raises(ValueError, match="b has P=3"):
        trajectory_distance(torch.randn(4, 2), torch.randn(4, 3))
    with pytest.raises(ValueError, match="a must have shape"):
        trajectory_distance(torch.randn(4), torch.randn(4, 2))
    with pytest.raises(ValueError, match="pairwise=True, a"):
        trajectory_distance(torch.randn(2, 3, 4, 2), torch.randn(3, 4, 2), pairwise=True)
    with pytest.raises(ValueError, match="T=4"):
        trajectory_distance(torch.randn(3, 4, 2), torch.randn(3, 5, 2), pairwise=True)
    with pytest.raises(TypeError, match=r"b must be a torch\.Tensor"):
        trajectory_distance(torch.randn(4, 2), [[0.0, 0.0]] * 4)


def _reference_contrastive(embeddings, distances, temperature):
    """Eq. (2) written out with Python loops, straight from the paper's description."""
    batch = len(embeddings)
    total = 0.0
    for i in range(batch):
        others = sorted((j for j in range(batch) if j != i), key=lambda j: (distances[i, j].item(), j))
        positive, negatives = others[0], others[len(others) - len(others) // 2 :]

        def sim(u, v):
            return (embeddings[u] @ embeddings[v] / (embeddings[u].norm() * embeddings[v].norm())).item()

        numerator = math.exp(sim(i, positive) / temperature)
        denominator = numerator + sum(math.exp(sim(i, n) / temperature) for n in negatives)
        total += -math.log(numerator / denominator)
    return total / batch


def test_contrastive_hand_computed_three_trajectories():
    # Anchor 0: positive 1 (d=1), negative 2 (d=3). Anchor 1: positive 0, negative 2. Anchor 2: positive 1,
    # negative 0. Cosine similarities: s01 = 0, s02 = -1, s12 = 0.
    z = torch.tensor([[1.0, 0.0], [0.0, 2.0], [-3.0, 0.0]])
    d = torch.tensor([[0.0, 1.0, 3.0], [1.0, 0.0, 2.0], [3.0, 2.0, 0.0]])
    tau = 0.5
    per_anchor = [
        math.log(1 + math.exp(-1 / tau)),  # -log(e^0 / (e^0 + e^{-1/tau}))
        math.log(2.0),  # -log(e^0 / (e^0 + e^0))
        math.log(1 + math.exp(-1 / tau)),
    ]
    expected = sum(per_anchor) / 3
    assert trajectory_contrastive_loss(z, d, temperature=tau).item() == pytest.approx(expected, rel=1e-6)


@pytest.mark.parametrize("batch", [3, 4, 7, 16])
def test_contrastive_matches_the_written_out_equation(batch):
    z = torch.randn(batch, Z_DIM)
    positions = torch.randn(batch, 10, 2)
    d = trajectory_distance(positions, positions, pairwise=True)
    for tau in (0.07, 1.0):
        got = trajectory_contrastive_loss(z, d, temperature=tau).item()
        assert got == pytest.approx(_reference_contrastive(z, d, tau), rel=1e-5)


def test_contrastive_ties_broken_by_batch_order():
    z = torch.randn(5, Z_DIM)
    d = torch.ones(5, 5)  # every trajectory equally far: positive = first other, negatives = last two
    assert trajectory_contrastive_loss(z, d).item() == pytest.approx(
        _reference_contrastive(z, d, 0.07), rel=1e-5
    )


def test_contrastive_identified_positive_beats_shuffled_assignment():
    # Two families far apart in trajectory space; embeddings that follow the families vs shuffled ones.
    family = torch.tensor([0, 0, 0, 0, 1, 1, 1, 1])
    positions = torch.randn(8, 10, 2) * 0.1 + (family.float() * 2 - 1)[:, None, None] * torch.tensor(
        [0.0, 5.0]
    )
    d = trajectory_distance(positions, positions, pairwise=True)
    aligned = torch.randn(8, Z_DIM) * 0.1 + (family.float() * 2 - 1)[:, None]
    shuffled = aligned[torch.tensor([0, 4, 1, 5, 2, 6, 3, 7])]
    assert trajectory_contrastive_loss(aligned, d) < 0.05
    assert trajectory_contrastive_loss(shuffled, d) > 1.0


def test_contrastive_temperature_divides_the_similarity():
    # With the positive identical and the negatives opposite, a temperature of 0.07 drives the loss to ~0;
    # the paper's literal "0.07 * sim" would leave it near log(1 + |T_n|) = log 2.
    z = torch.tensor([[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]])
    d = torch.tensor([[0.0, 1.0, 9.0], [1.0, 0.0, 2.0], [9.0, 2.0, 0.0]])
    loss_anchor_0_and_1 = math.log(1 + math.exp(-2 / 0.07))
    value = trajectory_contrastive_loss(z, d).item()
    # anchors 0 and 1: positive sim 1, negative sim -1; anchor 2: positive 1 (sim -1), negative 0 (sim -1).
    expected = (2 * loss_anchor_0_and_1 + math.log(2.0)) / 3
    assert value == pytest.approx(expected, rel=1e-6)
    assert 2 * loss_anchor_0_and_1 < 1e-10


def test_contrastive_gradient_reaches_embeddings_only():
    z = torch.randn(6, Z_DIM, requires_grad=True)
    d = torch.rand(6, 6, requires_grad=True)
    trajectory_contrastive_loss(z, d).backward()
    assert z.grad is not None and z.grad.abs().sum() > 0
    assert d.grad is None
    assert (d >= 0).all()  # the caller's distances are not modified (the diagonal is masked on a copy)


def test_contrastive_bad_input():
    with pytest.raises(ValueError, match="embeddings must hold at least 3 trajectories"):
        trajectory_contrastive_loss(torch.randn(2, Z_DIM), torch.zeros(2, 2))
    with pytest.raises(ValueError, match="distances must have shape"):
        trajectory_contrastive_loss(torch.randn(4, Z_DIM), torch.zeros(4, 3))
    with pytest.raises(ValueError, match="embeddings must have shape"):
        trajectory_contrastive_loss(torch.randn(4), torch.zeros(4, 4))
    with pytest.raises(ValueError, match="temperature"):
        trajectory_contrastive_loss(torch.randn(4, Z_DIM), torch.zeros(4, 4), temperature=0.0)
    with pytest.raises(ValueError, match="NaN"):
        trajectory_contrastive_loss(torch.randn(4, Z_DIM), torch.full((4, 4), float("nan")))


def test_behavior_cloning_hand_computed():
    predicted = torch.tensor([[[0.5, -0.5], [1.0, 1.0]]])
    action = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]])
    # pairs: 0.5 * (0.25 + 0.25) = 0.25 and 0.5 * 1 = 0.5; mean 0.375
    assert behavior_cloning_loss(predicted, action).item() == pytest.approx(0.375)
    with pytest.raises(ValueError, match="action must have the shape"):
        behavior_cloning_loss(predicted, action[..., :1])


def test_kl_to_standard_normal():
    assert (kl_to_standard_normal(torch.zeros(4, Z_DIM), torch.ones(4, Z_DIM)) == 0).all()
    loc, scale = torch.randn(4, Z_DIM), torch.rand(4, Z_DIM) + 0.1
    expected = torch.distributions.kl_divergence(
        torch.distributions.Normal(loc, scale), torch.distributions.Normal(0.0, 1.0)
    ).sum(-1)
    torch.testing.assert_close(kl_to_standard_normal(loc, scale), expected)
    with pytest.raises(ValueError, match="scale"):
        kl_to_standard_normal(loc, scale[:, :2])


def test_gaussian_reconstruction_loss():
    target = torch.randn(3, 5, 4)
    assert (gaussian_reconstruction_loss(target, target) == 0).all()
    torch.testing.assert_close(
        gaussian_reconstruction_loss(target + 2.0, target), torch.full((3,), 0.5 * 4.0 * 5 * 4)
    )
    with pytest.raises(ValueError, match="target"):
        gaussian_reconstruction_loss(target, target[:, :4])
