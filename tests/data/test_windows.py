"""trajectory_windows: windows inside episodes, strides, keys, leading dimensions, bad input."""

from __future__ import annotations

import pytest
import torch
from helpers import episodes_rollout
from tensordict import TensorDict

from torchrl_htse import _keys
from torchrl_htse.data import trajectory_windows


def test_windows_stay_inside_episodes():
    rollout = episodes_rollout({0: [6, 13]}, length=20)  # row 0: episodes 0-6, 7-13, 14-19; row 1: 0-19
    windows = trajectory_windows(rollout, window=5)
    starts = windows[_keys.OBSERVATION][:, 0, 0].tolist()
    # row 0: 0 (0-5), 7 (7-12), 14 (14-19); row 1 (offset 20): 20, 25, 30 (30-35); 35 would need 35-40
    assert starts == [0.0, 7.0, 14.0, 20.0, 25.0, 30.0]
    assert windows.batch_size == (6, 6)
    # consecutive steps, nothing else kept than the non-"next" entries
    assert (windows[_keys.OBSERVATION][..., 0].diff(dim=1) == 1).all()
    assert set(windows.keys()) == {_keys.OBSERVATION, _keys.POSITION, _keys.ACTION}


def test_windows_stride_keys_and_leading_dimensions():
    rollout = episodes_rollout({}, rows=6, length=10).reshape(2, 3, 10)
    windows = trajectory_windows(rollout, window=4, stride=1, keys=[_keys.POSITION])
    assert windows.batch_size == (6 * 6, 5)
    assert list(windows.keys()) == [_keys.POSITION]
    torch.testing.assert_close(windows[_keys.POSITION][7], rollout.reshape(6, 10)[_keys.POSITION][1, 1:6])


def test_windows_none_when_episodes_are_too_short():
    rollout = episodes_rollout({0: [2, 5, 8], 1: [3, 7]}, length=10)
    windows = trajectory_windows(rollout, window=4)
    assert windows.batch_size == (0, 5)
    assert trajectory_windows(episodes_rollout({}, length=3), window=4).batch_size == (0, 5)


def test_windows_bad_input():
    rollout = episodes_rollout({})
    with pytest.raises(ValueError, match="window"):
        trajectory_windows(rollout, window=0)
    with pytest.raises(ValueError, match="stride"):
        trajectory_windows(rollout, window=3, stride=0)
    with pytest.raises(ValueError, match="done_key"):
        trajectory_windows(rollout.exclude(("next", "done")), window=3)
    with pytest.raises(ValueError, match="done_key"):
        trajectory_windows(rollout, window=3, done_key=_keys.ACTION)
    with pytest.raises(ValueError, match="time dimension"):
        trajectory_windows(TensorDict({("next", "done"): torch.zeros(1, dtype=torch.bool)}, []), window=3)


def test_windows_of_point_episodes(point_rollout):
    random, scripted = point_rollout
    windows = trajectory_windows(random, window=50)
    assert windows.batch_size == (4 * 3, 51)  # starts 0, 50, 100 of each 200-step episode
    # Episodes that end at the goal, and random ones with a reset inside the rollout.
    for rollout in (scripted, random.reshape(-1)[None, 100:500]):
        windows = trajectory_windows(rollout, window=20, stride=5)
        assert windows.shape[0] > 0
        # Every window is a contiguous piece of one episode: no reset jump (a step moves at most
        # max_speed * dt = 0.05 per axis).
        steps = windows[_keys.POSITION].diff(dim=1).norm(dim=-1)
        assert steps.max() < 0.1
