"""No silently wrong run: kill -9 anywhere and resume exactly, checkpoints that prove themselves, NaN that stops."""

from __future__ import annotations

import json
import random
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import torch

from torchrl_htse.envs import PointEnv
from torchrl_htse.experiment import RecipeRun, RunDirectory
from torchrl_htse.htse import HTSEConfig

# pytest-xdist (make test): the unbroken run is computed once, on one worker
pytestmark = pytest.mark.xdist_group("reliability")

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "htse_point.py"

#: 30 steps per iteration against 200-step episodes, selections at 2, 4, 6, a periodic checkpoint at 4 and 8
TINY = [
    "--data-frames", "6400", "--data-envs", "16", "--embedding-steps", "10", "--embedding-hidden", "16",
    "--num-agents", "4", "--num-keep", "2", "--envs-per-agent", "2", "--steps-per-iteration", "30",
    "--iterations", "8", "--selection-interval", "2", "--final-iterations", "0", "--eval-interval", "2",
    "--checkpoint-interval", "4", "--no-progress",
]  # fmt: skip

#: runs the recipe and SIGKILLs itself right after it logs row ``STEP`` of ``FILE``: a crash with no clean-up
KILLER = """
import os, runpy, signal, sys
from torchrl_htse.experiment import RecipeRun
file, step, recipe = sys.argv[1], int(sys.argv[2]), sys.argv[3]
log = RecipeRun.log
def log_then_die(self, iteration, metrics, **kwargs):
    log(self, iteration, metrics, **kwargs)
    if kwargs.get("file", "metrics.csv") == file and iteration == step:
        os.kill(os.getpid(), signal.SIGKILL)
RecipeRun.log = log_then_die
sys.path.insert(0, os.path.dirname(recipe))
sys.argv = [recipe, *sys.argv[4:]]
runpy.run_path(recipe, run_name="__main__")
"""

CSVS = ("data.csv", "embedding.csv", "metrics.csv", "eval.csv", "selections.csv")


def run(*args: str, killer: tuple[str, int] | None = None) -> subprocess.CompletedProcess:
    command = [sys.executable, str(RECIPE), *args]
    if killer is not None:
        command = [sys.executable, "-c", KILLER, killer[0], str(killer[1]), str(RECIPE), *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=ROOT, check=False)


def only_run(folder: Path) -> Path:
    (path,) = folder.iterdir()
    return path


def comparable(run_dir: Path) -> dict:
    """What must be equal between an unbroken run and a killed-and-resumed one (wall-clock columns aside)."""
    summary = json.loads((run_dir / "summary.json").read_text())
    out = {"final": summary["final"], "returns": summary["final_returns"], "routes": summary["routes"]}
    for name in CSVS:
        rows = (run_dir / name).read_text().splitlines()
        header = rows[0].split(",")
        timed = {i for i, column in enumerate(header) if "time" in column or "fps" in column}
        out[name] = [[v for i, v in enumerate(row.split(",")) if i not in timed] for row in rows]
    return out


@pytest.fixture(scope="module")
def unbroken(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("unbroken")
    result = run(*TINY, "--runs", str(folder))
    assert result.returncode == 0, result.stderr[-3000:]
    return comparable(only_run(folder))


def kill_and_resume(tmp_path: Path, file: str, step: int) -> dict:
    result = run(*TINY, "--runs", str(tmp_path), killer=(file, step))
    assert result.returncode == -9, f"killed by SIGKILL; got {result.returncode}: {result.stderr[-2000:]}"
    run_dir = only_run(tmp_path)
    assert not (run_dir / "summary.json").exists()
    result = run("--resume", str(run_dir), "--no-progress")
    assert result.returncode == 0, result.stderr[-3000:]
    return comparable(run_dir)


@pytest.mark.parametrize(
    ("file", "step"),
    [("data.csv", 1), ("metrics.csv", 1)],
    ids=["data policy", "population before its first periodic checkpoint"],
)
def test_kill_9_then_resume_equals_the_unbroken_run(tmp_path, unbroken, file, step):
    resumed = kill_and_resume(tmp_path, file, step)
    for key, value in unbroken.items():
        assert resumed[key] == value, key


#: every stage, between checkpoints, and random points in the population stage
KILL_POINTS = [("data.csv", 2), ("embedding.csv", 10), ("metrics.csv", 3), ("metrics.csv", 6)]
KILL_POINTS += [
    ("metrics.csv", random.Random(0).randint(1, 7)),
    ("eval.csv", 2 * random.Random(1).randint(1, 3)),
]


@pytest.mark.slow
@pytest.mark.parametrize(("file", "step"), KILL_POINTS)
def test_kill_9_anywhere_then_resume_equals_the_unbroken_run(tmp_path, unbroken, file, step):
    resumed = kill_and_resume(tmp_path, file, step)
    for key, value in unbroken.items():
        assert resumed[key] == value, key


# -- checkpoints that prove themselves ----------------------------------------------------------------------
def flip_byte(path: Path, at: float = 0.5) -> None:
    data = bytearray(path.read_bytes())
    data[int(len(data) * at)] ^= 0xFF
    path.write_bytes(bytes(data))


def test_a_flipped_byte_in_a_checkpoint_is_refused_naming_the_file(tmp_path):
    run_dir = RunDirectory(tmp_path, "r")
    for i in (1, 2):
        run_dir.save_checkpoint({"iteration": i, "w": torch.arange(1000.0)})
    previous = run_dir.checkpoints / "last.pt.prev"
    assert torch.load(previous, weights_only=False)["iteration"] == 1, "the previous good one is kept"
    assert run_dir.load_checkpoint()["iteration"] == 2
    flip_byte(run_dir.checkpoints / "last.pt")
    with pytest.raises(ValueError, match=r"last\.pt does not match its hash.*last\.pt\.prev checks out"):
        run_dir.load_checkpoint()
    run_dir.save_checkpoint({"iteration": 3}, "embedding_model.pt")
    flip_byte(run_dir.checkpoints / "embedding_model.pt", at=0.9)
    with pytest.raises(ValueError, match=r"embedding_model\.pt does not match its hash"):
        run_dir.load_checkpoint("embedding_model.pt")
    (run_dir.checkpoints / "embedding_model.pt").write_bytes(b"PK\x03\x04 cut short")
    (
        run_dir.checkpoints / "embedding_model.pt.sha256"
    ).unlink()  # a file saved before hashes: read, and refused
    with pytest.raises(ValueError, match=r"embedding_model\.pt cannot be read.*no earlier checkpoint"):
        run_dir.load_checkpoint("embedding_model.pt")


def test_a_resume_from_a_cut_config_names_the_file(tmp_path):
    run = RecipeRun(HTSEConfig(runs=tmp_path, progress=False), "htse")
    config = run.path / "config.json"
    config.write_text(config.read_text()[:40])
    with pytest.raises(ValueError, match=r"config\.json is not valid JSON"):
        RecipeRun(HTSEConfig(resume=run.path), "htse")


def test_run_directories_of_one_name_at_one_instant_are_distinct(tmp_path):
    paths: list[Path] = []
    barrier = threading.Barrier(16)

    def make():
        barrier.wait()
        paths.append(RunDirectory(tmp_path, "same").path)

    threads = [threading.Thread(target=make) for _ in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(paths)) == 16, "mkdir without exist_ok: no two runs share a directory"


# -- NaN stops the run -----------------------------------------------------------------------------------------
def test_navigation_envs_refuse_non_finite_actions():
    env = PointEnv(3, seed=0)
    td = env.reset()
    td["action"] = torch.tensor([[0.0, 0.0], [float("nan"), 0.0], [0.0, float("inf")]])
    with pytest.raises(ValueError, match=r"action must be finite.*2 of 3 envs"):
        env.step(td)


def nan_after(steps: int):
    """A POINT env whose observations turn NaN after ``steps`` steps of its life (a simulator that breaks)."""
    from torchrl.envs import Transform, TransformedEnv

    class NaNObservations(Transform):
        calls = 0

        def _call(self, next_tensordict):
            self.calls += 1
            if self.calls > steps:
                next_tensordict["observation"] = torch.full_like(next_tensordict["observation"], float("nan"))
            return next_tensordict

        def _reset(self, tensordict, tensordict_reset):
            return tensordict_reset

    def make(batch_shape, seed=None):
        return TransformedEnv(PointEnv(batch_shape, seed=seed), NaNObservations())

    return make


@pytest.mark.parametrize(("steps", "stage"), [(5, "1/3 data policy"), (250, "population")])
def test_nan_observations_stop_the_run_naming_the_stage(tmp_path, steps, stage):
    from torchrl_htse.tasks import Task, register_task

    register_task(Task.from_env(nan_after(steps), max_steps=200, name=f"nan_{steps}"), overwrite=True)
    sys.path.insert(0, str(ROOT / "recipes"))
    try:
        import htse_point
    finally:
        sys.path.remove(str(ROOT / "recipes"))
    # each env counts its own steps: the data policy's (one 200-step rollout) sees NaN at step 6, or never;
    # the population's (100-step iterations) at step 251, in iteration 3
    cfg = HTSEConfig.for_task(
        f"nan_{steps}", data_frames=3200, data_envs=16, embedding_steps=5, embedding_hidden=16, num_agents=4,
        num_keep=2, envs_per_agent=2, iterations=4, runs=tmp_path, progress=False,
    )  # fmt: skip
    with pytest.raises(ValueError, match="NaN") as caught:
        htse_point.main(cfg)
    notes = " ".join(getattr(caught.value, "__notes__", []))
    assert f"stopped in stage '{stage}'" in notes, notes
    if stage == "population":  # the policy's NaN actions are refused by the env before PPO sees them
        assert "its last checkpoint is kept" in notes


def test_the_learner_refuses_a_nan_batch_and_reports_a_nan_update():
    from torchrl_htse.experiment import PopulationConfig, make_population

    population = make_population(PopulationConfig(num_agents=2, envs_per_agent=2, steps_per_iteration=8))
    batch = next(iter(population.collector))
    broken = batch.clone()
    broken["next", "reward"][1] = float("nan")
    from torchrl_htse.population import NonFiniteError

    with pytest.raises(NonFiniteError, match=r"'reward'\) holds NaN or inf for agents \[1\]") as caught:
        population.ppo.update(broken)
    assert caught.value.agents == [1]
    for group in population.ppo.optimizer.param_groups:
        group["lr"] = float("inf")
    with pytest.raises(NonFiniteError, match="NaN or inf"):
        population.ppo.update(batch)
    population.collector.shutdown()


def test_a_deleted_checkpoint_restarts_the_population_stage_without_duplicate_rows(tmp_path, capsys):
    run = RecipeRun(HTSEConfig(runs=tmp_path, progress=False), "htse")
    for i in (1, 2, 3):
        run.log(i, {"train/x": i})
    again = RecipeRun(HTSEConfig(resume=run.path, progress=False), "htse")
    assert again.resume_state() is None
    assert "last.pt is missing" in capsys.readouterr().out
    assert (run.path / "metrics.csv").read_text().splitlines() == ["iteration,train/x"]


def test_a_studys_wall_time_counts_an_attempt_whose_driver_dies(tmp_path, monkeypatch):
    """wall_time.json grows while the recipe runs, so a driver killed mid-run (a session ended, a node lost)
    leaves the time its attempt took, and the next attempt adds to it."""
    from torchrl_htse.study import RunSpec, _execute

    monkeypatch.setattr(_execute, "WALL_TIME_EVERY", 0.1)
    script = tmp_path / "slow_recipe.py"
    script.write_text("import time\ntime.sleep(1.5)\n")
    spec = RunSpec("slow", script, tmp_path / "slow")
    spec.folder.mkdir()
    (spec.folder / _execute.WALL_TIME).write_text(json.dumps({"wall_time_s": 100.0}))  # an earlier attempt
    seen: list[float] = []

    def watch():
        for _ in range(30):
            threading.Event().wait(0.05)
            path = spec.folder / _execute.WALL_TIME
            seen.append(json.loads(path.read_text())["wall_time_s"])

    watcher = threading.Thread(target=watch)
    watcher.start()
    attempt = _execute.run_attempt(spec, str(tmp_path), sys.executable)
    watcher.join()
    total = json.loads((spec.folder / _execute.WALL_TIME).read_text())["wall_time_s"]
    assert 100.0 < max(seen) < total, "written while the recipe ran, before it ended"
    assert total == pytest.approx(100.0 + attempt.wall_time_s) and attempt.wall_time_s >= 1.5
