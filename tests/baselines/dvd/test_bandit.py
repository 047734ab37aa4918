"""DvDBandit, the lambda bandit: its feedback, the arm it prefers, warm-up, state and bad input."""

from __future__ import annotations

import pytest

from torchrl_htse.baselines.dvd import DvDBandit


def test_bandit_feedback_is_improvement_over_the_lookback_window():
    bandit = DvDBandit((0.0, 0.5), lookback=2, warmup=0, seed=0)
    for score in [1.0, 2.0, 3.0, 3.0, 1.0, 4.0]:
        bandit.sample()
        bandit.update(score)
    assert [f for _, _, f in bandit.history] == [None, None, 1.0, 0.5, 0.0, 1.0]


def test_bandit_prefers_the_arm_that_improves_and_forgets_outside_its_window():
    bandit = DvDBandit((0.0, 0.5), lookback=1, warmup=0, window=20, seed=1)
    score = 0.0
    for _ in range(60):  # arm 1 always improves the score, arm 0 never does
        arm_value = bandit.sample()
        score = score + 1.0 if arm_value == 0.5 else score - 1.0
        bandit.update(score)
    counts = [0, 0]
    for _ in range(200):
        bandit.sample()
        counts[bandit.arm] += 1
        bandit._pending = False  # draw without feedback
    assert counts[1] > 180, counts
    alpha_beta = bandit.posterior()
    assert sum(a + b - 2 for a, b in alpha_beta) == 20  # only the last `window` feedbacks count


def test_bandit_warmup_is_uniform_and_state_round_trips():
    bandit = DvDBandit((0.0, 0.1, 0.5), warmup=30, seed=2)
    seen = set()
    for k in range(30):
        seen.add(bandit.sample())
        bandit.update(float(k % 7))
    assert seen == {0.0, 0.1, 0.5}
    state = bandit.state_dict()
    copy = DvDBandit((0.0, 0.1, 0.5), warmup=30, seed=99)
    copy.load_state_dict(state)
    for k in range(10):
        assert bandit.sample() == copy.sample()
        bandit.update(float(k))
        copy.update(float(k))
    with pytest.raises(ValueError, match="arms"):
        DvDBandit((0.0, 0.5)).load_state_dict(state)


def test_bandit_bad_input_fails_early():
    with pytest.raises(ValueError, match="arms"):
        DvDBandit((0.5,))
    with pytest.raises(ValueError, match="window"):
        DvDBandit(window=0)
    bandit = DvDBandit()
    with pytest.raises(ValueError, match="sample"):
        bandit.update(1.0)
    bandit.sample()
    with pytest.raises(ValueError, match="score"):
        bandit.update(float("nan"))
