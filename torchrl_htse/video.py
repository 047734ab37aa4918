"""Videos of evaluation episodes: frames per agent, tiled side by side, written as a GIF or MP4.

A task draws its own frames through :attr:`~torchrl_htse.tasks.Task.render`, ``render(episode, steps, size)
-> uint8 [N, F, H, W, 3]``: POINT and MAZE replay the recorded positions in their MuJoCo model, rendered
offscreen (:func:`mujoco_navigation_frames`; ``MUJOCO_GL`` picks the GL backend when MuJoCo is first
imported: ``egl`` renders without a screen, and ``python -m torchrl_htse.show`` sets it where there is none);
the intersection animates the ego and the crossing cars (:func:`~torchrl_htse.envs.intersection_frames`). Any
other task, or a MuJoCo task on a machine without GL, gets :func:`trajectory_frames`: a matplotlib animation of
the behaviour trajectories over the task's layout. :func:`torchrl_htse.show.episode_video` picks the way and says
which it took.

Files are written with `imageio <https://imageio.readthedocs.io>`_: it is already installed with gymnasium's
MuJoCo extras, writes GIFs through Pillow (a dependency of matplotlib, so nothing more to install) and MP4
where its ffmpeg plugin (``pip install imageio-ffmpeg``) is present.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> frames = trajectory_frames(None, torch.rand(2, 6, 2), torch.tensor([6, 4]), [0, 2, 5], size=64)
    >>> frames.shape  # [N agents, F frames, H, W, RGB]
    (2, 3, 64, 64, 3)
    >>> path = write_video(tile_frames(frames, ["agent 0", "agent 1"]), Path(tempfile.mkdtemp()) / "ep.gif")
    >>> count_frames(path)
    3
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from torchrl_htse._validation import check_positive

if TYPE_CHECKING:
    from torchrl_htse.envs._layout import NavigationLayout

__all__ = [
    "RenderUnavailable",
    "count_frames",
    "frame_steps",
    "mujoco_navigation_frames",
    "tile_frames",
    "trajectory_frames",
    "write_video",
]

#: The most trail points drawn behind a MuJoCo-rendered agent (each costs rendering time).
TRAIL_POINTS = 15
#: Video file types :func:`write_video` writes.
VIDEO_SUFFIXES = (".gif", ".mp4")


class RenderUnavailable(RuntimeError):
    """The task's renderer cannot run here (e.g. no OpenGL for MuJoCo's offscreen rendering)."""


def frame_steps(length: int, max_frames: int) -> list[int]:
    """The steps drawn for an episode of ``length`` steps: every one, or evenly strided to at most ``max_frames``.

    The last step is always drawn, so the video ends where the episode ended.

    Examples:
        >>> frame_steps(5, 10), frame_steps(10, 4)
        ([0, 1, 2, 3, 4], [0, 3, 6, 9])
    """
    if not (isinstance(length, int) and length >= 1):
        raise ValueError(f"length must be an int >= 1, got {length!r}")
    if not (isinstance(max_frames, int) and max_frames >= 2):
        raise ValueError(f"max_frames must be an int >= 2, got {max_frames!r}")
    stride = -(-(length - 1) // (max_frames - 1)) if length > max_frames else 1
    steps = list(range(0, length, stride))
    if steps[-1] != length - 1:
        steps.append(length - 1)
    return steps


def tile_frames(frames: np.ndarray, labels: Sequence[str] | None = None, *, columns: int = 5) -> np.ndarray:
    """Agents' frames ``[N, F, H, W, 3]`` side by side (rows of ``columns``), one video ``[F, H', W', 3]``.

    ``labels`` (one per agent) are written in each panel's top-left corner.
    """
    frames = np.asarray(frames)
    if frames.ndim != 5 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be uint8 [N, F, H, W, 3], got {frames.dtype} {frames.shape}")
    if labels is not None and len(labels) != frames.shape[0]:
        raise ValueError(f"labels must have one entry per agent ({frames.shape[0]}), got {len(labels)}")
    n, f, h, w, _ = frames.shape
    cols = min(columns, n)
    rows = -(-n // cols)
    gap = 2
    out = np.full((f, rows * h + (rows - 1) * gap, cols * w + (cols - 1) * gap, 3), 255, dtype=np.uint8)
    for i in range(n):
        r, c = divmod(i, cols)
        out[:, r * (h + gap) : r * (h + gap) + h, c * (w + gap) : c * (w + gap) + w] = frames[i]
    if labels is not None:
        from PIL import Image, ImageDraw

        for t in range(f):
            image = Image.fromarray(out[t])
            draw = ImageDraw.Draw(image)
            for i, label in enumerate(labels):
                r, c = divmod(i, cols)
                x, y = c * (w + gap) + 3, r * (h + gap) + 2
                draw.rectangle((x - 1, y - 1, x + 6 * len(label) + 1, y + 11), fill=(255, 255, 255))
                draw.text((x, y), label, fill=(0, 0, 0))
            out[t] = np.asarray(image)
    return out


def write_video(frames: np.ndarray, path: str | Path, *, fps: float = 20.0) -> Path:
    """Write ``frames`` ``[F, H, W, 3]`` (uint8) as a GIF or MP4 (by ``path``'s suffix), atomically.

    Raises:
        ValueError: for another suffix, or an MP4 without imageio's ffmpeg plugin (naming what to install).
    """
    import imageio.v3 as iio

    path = Path(path)
    if path.suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"path must end in one of {VIDEO_SUFFIXES}, got {path.name!r}")
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or frames.shape[0] < 1:
        raise ValueError(f"frames must be uint8 [F >= 1, H, W, 3], got {frames.dtype} {frames.shape}")
    check_positive("fps", fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    if path.suffix == ".gif":
        # every frame a full frame (no inter-frame optimisation), so that a reader counts them all
        iio.imwrite(tmp, frames, extension=".gif", duration=1000.0 / fps, loop=0, optimize=False, disposal=2)
    else:
        try:
            iio.imwrite(tmp, frames, extension=".mp4", fps=fps, codec="libx264", macro_block_size=1)
        except Exception as error:  # no ffmpeg backend: say what to install
            tmp.unlink(missing_ok=True)
            raise ValueError(
                f"writing {path.name} needs imageio's ffmpeg plugin (pip install imageio-ffmpeg); "
                f"a .gif needs nothing more ({type(error).__name__}: {error})"
            ) from error
    tmp.replace(path)
    return path


def count_frames(path: str | Path) -> int:
    """The number of frames in a video file (decoded, so a file that does not decode raises)."""
    import imageio.v3 as iio

    return sum(1 for _ in iio.imiter(Path(path)))


def _valid_positions(positions: torch.Tensor, lengths: torch.Tensor, steps: Sequence[int]) -> np.ndarray:
    """Positions ``[N, F, D]`` at ``steps``, each agent holding its last valid position after its episode."""
    positions = torch.as_tensor(positions).detach().cpu().float()
    last = torch.as_tensor(lengths).long().clamp(min=1) - 1
    index = torch.minimum(torch.as_tensor(list(steps))[None, :], last[:, None])
    return torch.gather(positions, 1, index[..., None].expand(-1, -1, positions.shape[-1])).numpy()


def mujoco_navigation_frames(
    layout: NavigationLayout,
    positions: torch.Tensor,
    lengths: torch.Tensor,
    steps: Sequence[int],
    *,
    size: int = 200,
) -> np.ndarray:
    """Frames ``[N, F, size, size, 3]`` of a point mass replaying ``positions`` ``[N, T, 2]`` in the layout's model.

    The point mass's joints are its x and y, so setting them to the recorded positions replays the episode
    exactly; a top-down camera sees the whole arena, and the path so far is drawn as a trail.

    Raises:
        RenderUnavailable: when MuJoCo cannot open an OpenGL context (set ``MUJOCO_GL`` to ``egl`` or ``osmesa``).
    """
    import mujoco

    from torchrl_htse.envs._mjcf import render_model

    model = render_model(layout)
    data = mujoco.MjData(model)
    try:
        renderer = mujoco.Renderer(model, size, size)
    except Exception as error:  # no GL: the caller falls back to an animation
        raise RenderUnavailable(
            f"MuJoCo offscreen rendering failed with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r} (set MUJOCO_GL=egl "
            f"or osmesa before MuJoCo is imported; {type(error).__name__}: {error})"
        ) from error
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    x0, x1, y0, y1 = layout.arena
    camera.lookat[:] = [(x0 + x1) / 2, (y0 + y1) / 2, 0.0]
    camera.elevation, camera.azimuth = -90.0, 90.0
    camera.distance = 1.25 * max(x1 - x0, y1 - y0)
    xy = _valid_positions(positions, lengths, steps)
    frames = np.empty((xy.shape[0], xy.shape[1], size, size, 3), dtype=np.uint8)
    eye = np.eye(3).flatten()
    try:
        for i in range(xy.shape[0]):
            for f in range(xy.shape[1]):
                data.qpos[:2] = xy[i, f]
                mujoco.mj_forward(model, data)
                renderer.update_scene(data, camera=camera)
                scene = renderer.scene
                scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
                scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
                trail = xy[i, : f + 1 : max(1, (f + 1) // TRAIL_POINTS)]
                for past in trail:
                    if scene.ngeom >= scene.maxgeom:
                        break
                    mujoco.mjv_initGeom(
                        scene.geoms[scene.ngeom],
                        type=mujoco.mjtGeom.mjGEOM_BOX,
                        size=[0.012, 0.012, 0.001],
                        pos=[past[0], past[1], 0.0],
                        mat=eye,
                        rgba=[0.2, 0.3, 0.9, 0.6],
                    )
                    scene.ngeom += 1
                frames[i, f] = renderer.render()
    finally:
        renderer.close()
    return frames


def trajectory_frames(
    background: Any,
    positions: torch.Tensor,
    lengths: torch.Tensor,
    steps: Sequence[int],
    *,
    size: int = 200,
) -> np.ndarray:
    """Frames ``[N, F, size, size, 3]`` of each agent's behaviour trajectory drawn up to each step (matplotlib).

    Works for any task: ``background`` is what :func:`~torchrl_htse.plotting.draw_background` draws under it
    (a layout, a task's ``draw``, or None for axes that fit every agent's path).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from torchrl_htse.plotting import as_plane, draw_background

    plane = as_plane(positions)
    xy = _valid_positions(plane, lengths, range(plane.shape[1]))
    steps = list(steps)
    frames = np.empty((xy.shape[0], len(steps), size, size, 3), dtype=np.uint8)
    low, high = xy.reshape(-1, 2).min(0), xy.reshape(-1, 2).max(0)
    pad = 0.05 * max(float((high - low).max()), 1e-6)
    dpi = 100
    for i in range(xy.shape[0]):
        fig = Figure(figsize=(size / dpi, size / dpi), dpi=dpi)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_axes((0.02, 0.02, 0.96, 0.96))
        draw_background(ax, background)
        if background is None:
            ax.set_xlim(low[0] - pad, high[0] + pad)
            ax.set_ylim(low[1] - pad, high[1] + pad)
        ax.set_xticks([])
        ax.set_yticks([])
        (line,) = ax.plot([], [], color="tab:blue", linewidth=1.2)
        (dot,) = ax.plot([], [], "o", color="tab:blue", markersize=5)
        for f, step in enumerate(steps):
            line.set_data(xy[i, : step + 1, 0], xy[i, : step + 1, 1])
            dot.set_data(xy[i, step : step + 1, 0], xy[i, step : step + 1, 1])
            canvas.draw()
            frames[i, f] = np.asarray(canvas.buffer_rgba())[:size, :size, :3]
    return frames
