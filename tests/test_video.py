"""Videos (torchrl_htse.video): frame selection, tiling, files that decode to the frames written,
trajectory animations."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import point_evaluation

from torchrl_htse.video import count_frames, frame_steps, tile_frames, trajectory_frames, write_video


@pytest.mark.parametrize(("length", "most"), [(1, 5), (7, 7), (200, 12), (401, 120), (13, 2)])
def test_frame_steps_start_and_end_with_the_episode_and_stay_within_the_budget(length, most):
    steps = frame_steps(length, most)
    assert steps[0] == 0 and steps[-1] == length - 1
    assert len(steps) <= most and steps == sorted(set(steps))


def test_frame_steps_refuses_bad_arguments():
    with pytest.raises(ValueError, match="length"):
        frame_steps(0, 5)
    with pytest.raises(ValueError, match="max_frames"):
        frame_steps(5, 1)


def test_tile_frames_places_each_agent_in_its_panel():
    frames = np.zeros((3, 2, 8, 10, 3), dtype=np.uint8)
    for i in range(3):
        frames[i] = 50 * (i + 1)
    video = tile_frames(frames, columns=2)
    assert video.shape == (2, 2 * 8 + 2, 2 * 10 + 2, 3)
    assert video[0, 0, 0, 0] == 50 and video[0, 0, 12, 0] == 100 and video[0, 10, 0, 0] == 150
    assert video[0, 10, 12, 0] == 255, "an empty panel stays white"
    with pytest.raises(ValueError, match="labels"):
        tile_frames(frames, ["a"])
    with pytest.raises(ValueError, match="uint8"):
        tile_frames(frames.astype(np.float32))


def test_write_video_writes_a_gif_of_every_frame(tmp_path):
    frames = np.random.default_rng(0).integers(0, 255, (7, 16, 24, 3), dtype=np.uint8)
    path = write_video(frames, tmp_path / "v.gif", fps=10)
    assert count_frames(path) == 7
    assert not list(tmp_path.glob(".*")), "no temporary file left behind"
    with pytest.raises(ValueError, match="must end in"):
        write_video(frames, tmp_path / "v.avi")
    with pytest.raises(ValueError, match="frames"):
        write_video(frames[0], tmp_path / "w.gif")


def test_trajectory_frames_draw_the_path_so_far():
    evaluation = point_evaluation(1, 9)
    frames = trajectory_frames(None, evaluation.positions, evaluation.lengths, [0, 8], size=48)
    drawn = (frames[0] != 255).any(-1).sum((1, 2))
    assert drawn[1] > drawn[0], "the last frame shows the whole path"
