"""Every recipe runs end to end as a subprocess with a tiny budget; the default POINT run solves it (slow)."""

from __future__ import annotations

import contextlib
import csv
import io
import itertools
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_recipe(script: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "recipes" / script), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        cwd=ROOT,
    )


def test_envs_demo_writes_a_run_directory(tmp_path):
    result = run_recipe("envs_demo.py", "--random-walkers", "16", "--runs", str(tmp_path))
    assert result.returncode == 0, result.stderr
    (run,) = tmp_path.iterdir()
    assert json.loads((run / "config.json").read_text())["random_walkers"] == 16
    summary = json.loads((run / "summary.json").read_text())
    assert summary["point"]["round above"]["success_rate"] == 1.0
    assert summary["point"]["straight at goal"]["success_rate"] == 0.0
    assert len((run / "metrics.csv").read_text().splitlines()) == 1 + 9
    assert len(list((run / "figures").glob("*.png"))) == 9


def test_recipe_help_lists_fields():
    result = run_recipe("envs_demo.py", "--help")
    assert result.returncode == 0 and "--random-walkers" in result.stdout


def assert_zoos_replay(zoos: dict[Path, list[float]]) -> list:
    """Each zoo records ``zoos[path]`` and replays to it (the zoo itself is tested in tests/test_zoo.py)."""
    from torchrl_htse.zoo import load_population

    loaded = [load_population(path) for path in zoos]
    for zoo, expected in zip(loaded, zoos.values(), strict=True):
        returns = [agent.return_ for agent in zoo.agents]
        assert returns == expected, "the zoo records the run's evaluation"
        assert zoo.evaluate().returns.tolist() == returns, (
            "a deterministic rollout of each agent gives its return"
        )
        assert all(isinstance(agent.route, str) for agent in zoo.agents)
    return loaded


def show_cli(*args: str) -> str:
    """``python -m torchrl_htse.show ARGS`` in this process; what it printed (``SystemExit`` on refusal)."""
    from torchrl_htse.show import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        main(list(args))
    return out.getvalue()


def assert_show(run: Path, *args: str, rendered: bool = True) -> dict:
    """``show RUN --video``: figures, one table row per agent, a video that decodes to the frames asked for
    (every agent's episode side by side); returns what it wrote and printed."""
    out = run / "show"
    stdout = show_cli(str(run), "--video", "--max-frames", "12", "--size", "64", *args)
    from torchrl_htse.video import count_frames, frame_steps
    from torchrl_htse.zoo import load_population

    zoo = load_population(run / "zoo.pt")
    rows = (out / "agents.csv").read_text().splitlines()
    assert len(rows) == 1 + len(zoo.agents), "one row per agent"
    header = rows[0].split(",")
    assert header[:4] == ["agent", "return", "replayed", "success"] and "nearest" in header
    for row in rows[1:]:
        cells = dict(zip(header, row.split(",")))
        assert float(cells["return"]) == pytest.approx(float(cells["replayed"])), "replayed as recorded"
    longest = max(agent.length for agent in zoo.agents)
    assert count_frames(out / "video.gif") == len(frame_steps(longest, 12))
    assert ("rendered by the task" in stdout) == rendered, stdout
    figures = {p.name for p in out.glob("*.png")}
    assert "reward_curves.png" in figures
    return {"figures": figures, "stdout": stdout, "header": header}


TINY_HTSE = [
    "--data-frames",
    "6400",
    "--data-envs",
    "16",
    "--embedding-steps",
    "10",
    "--embedding-hidden",
    "16",
    "--num-agents",
    "4",
    "--num-keep",
    "2",
    "--envs-per-agent",
    "2",
    "--steps-per-iteration",
    "40",
    "--selection-interval",
    "2",
    "--eval-interval",
    "2",
    "--checkpoint-interval",
    "2",
    "--no-progress",
]


def test_htse_point_runs_end_to_end_and_resumes(tmp_path):
    result = run_recipe("htse_point.py", *TINY_HTSE, "--iterations", "5", "--runs", str(tmp_path))
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    for name in [
        "config.json",
        "data.csv",
        "embedding.csv",
        "metrics.csv",
        "eval.csv",
        "selections.json",
        "summary.json",
    ]:
        assert (run / name).exists(), name
    assert {p.name for p in (run / "figures").iterdir()} == {
        "best_trajectories.png",
        "reward_curves.png",
        "selection_snapshots.png",
        "timeline.png",
    }
    assert {p.name for p in (run / "checkpoints").iterdir()} == {
        "embedding_model.pt", "embedding_model.pt.sha256", "last.pt", "last.pt.sha256", "last.pt.prev",
        "last.pt.prev.sha256", "agents",
    }, "each checkpoint with its hash, and the previous good one"  # fmt: skip
    kept = sorted(p.name for p in (run / "checkpoints" / "agents").glob("*.pt"))
    assert kept == ["000002.pt", "000004.pt", "000005.pt"], "the agents of every evaluation are kept"
    selections = json.loads((run / "selections.json").read_text())
    # the recipe's default leaves the last interval without selection: none after iteration 4 of 5
    assert [s["iteration"] for s in selections] == [2]
    assert all(len(s["kept"]) == 2 and len(s["mutated"]) == 2 for s in selections)
    summary = json.loads((run / "summary.json").read_text())
    assert set(summary["final"]) >= {"median_return", "success_rate", "routes", "qd_score", "vendi_score"}
    # the same zoo rebuilt from the last checkpoint (HTSE: the codes and embedding model too), and the agents
    # of an earlier evaluation, whose zoo records that evaluation's returns (a row of eval.csv)
    from torchrl_htse.zoo import export_run

    export_run(run, tmp_path / "rebuilt.pt")
    export_run(run, iteration=2)
    header, *rows = [line.split(",") for line in (run / "eval.csv").read_text().splitlines()]
    row = dict(zip(header, next(r for r in rows if r[0] == "2")))
    at_2 = [float(row[f"eval/return_agent{i}"]) for i in range(4)]
    assert at_2 == pytest.approx(selections[0]["returns"]), (
        "evaluated before selecting: the population it saw"
    )
    posts = {r[0]: dict(zip(header, r))["post/median_return"] for r in rows}
    assert posts["2"] != "nan" and posts["4"] == "nan", "the evaluation after a selection in its own columns"
    final = summary["final_returns"]
    zoos = assert_zoos_replay({run / "zoo.pt": final, tmp_path / "rebuilt.pt": final, run / "zoo-2.pt": at_2})
    assert all(agent.z is not None and agent.embedding is not None for zoo in zoos for agent in zoo.agents)
    shown = assert_show(run)
    assert {"best_trajectories.png"} <= shown["figures"] and "embedding_distance" in shown["header"]

    # resume with a longer budget: training goes on from iteration 5, the earlier stages are not redone
    config = json.loads((run / "config.json").read_text())
    config["iterations"] = 7
    (run / "config.json").write_text(json.dumps(config))
    data_rows = (run / "data.csv").read_text()
    result = run_recipe("htse_point.py", "--resume", str(run))
    assert result.returncode == 0, result.stderr[-3000:]
    iterations = [int(line.split(",")[0]) for line in (run / "metrics.csv").read_text().splitlines()[1:]]
    assert iterations == [1, 2, 3, 4, 5, 6, 7]
    assert (run / "data.csv").read_text() == data_rows
    # iteration 4 passed without a selection in the first run (its last interval); 6 is in the new last one
    assert [s["iteration"] for s in json.loads((run / "selections.json").read_text())] == [2]


def test_htse_point_trains_the_last_population_without_selections(tmp_path):
    result = run_recipe(
        "htse_point.py", *TINY_HTSE, "--iterations", "7", "--final-iterations", "3", "--runs", str(tmp_path)
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    assert [s["iteration"] for s in json.loads((run / "selections.json").read_text())] == [2]
    assert json.loads((run / "summary.json").read_text())["selections"] == 1


def test_htse_elitist_selection_carries_its_kept_agents_across_a_resume(tmp_path):
    args = [*TINY_HTSE, "--elitist", "--final-iterations", "0", "--runs", str(tmp_path)]
    result = run_recipe("htse_point.py", *args, "--iterations", "5")
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    config = json.loads((run / "config.json").read_text())
    assert config["elitist"] is True
    config["iterations"] = 7
    (run / "config.json").write_text(json.dumps(config))
    result = run_recipe("htse_point.py", "--resume", str(run))
    assert result.returncode == 0, result.stderr[-3000:]
    selections = json.loads((run / "selections.json").read_text())
    assert [s["iteration"] for s in selections] == [2, 4, 6]
    assert selections[0]["elite_returns"] == [], "nothing kept before the first selection"
    for before, after in itertools.pairwise(selections):
        # the candidates from earlier are what the previous selection kept, with the returns measured then:
        # the agents it kept from the population, and the earlier ones it brought back
        kept = sorted(before["returns"][i] for i in before["kept"])
        assert len(after["elite_returns"]) == 2
        from_population = [r for r in after["elite_returns"] if r in kept]
        assert sorted(from_population) == kept
        assert all(r in before["elite_returns"] for r in after["elite_returns"] if r not in kept)
        assert len(after["kept"]) + len(after["restored"]) == 2 and len(after["mutated"]) == 2
    header = (run / "selections.csv").read_text().splitlines()[0].split(",")
    assert "select/restored" in header


def test_htse_final_recall_ends_the_run_with_a_selection_that_mutates_no_one(tmp_path):
    args = [*TINY_HTSE, "--elitist", "--final-recall", "--final-iterations", "0", "--runs", str(tmp_path)]
    result = run_recipe("htse_point.py", *args, "--iterations", "5")
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    selections = json.loads((run / "selections.json").read_text())
    assert [s["iteration"] for s in selections] == [2, 4, 5]
    assert [len(s["mutated"]) for s in selections] == [2, 2, 0]
    assert len(selections[-1]["kept"]) + len(selections[-1]["restored"]) == 2
    rows = list(csv.DictReader((run / "eval.csv").open()))
    last = rows[-1]
    assert last["iteration"] == "5" and last["post/median_return"] != "nan"
    # the trained population in eval/, the one after the recall in post/ and in the summary
    summary = json.loads((run / "summary.json").read_text())
    assert summary["final"]["median_return"] == pytest.approx(float(last["post/median_return"]))
    trained = [float(last[f"eval/return_agent{i}"]) for i in range(4)]
    recalled = {int(slot) for slot in selections[-1]["restored"]}
    for slot in set(range(4)) - recalled:
        assert summary["final_returns"][slot] == pytest.approx(trained[slot])


def test_htse_recipe_refuses_bad_config(tmp_path):
    result = run_recipe("htse_point.py", "--theta", "1.5", "--runs", str(tmp_path))
    assert result.returncode != 0 and "theta" in result.stderr


def test_htse_maze_runs_end_to_end(tmp_path):
    result = run_recipe("htse_maze.py", *TINY_HTSE, "--iterations", "2", "--wandb", "--runs", str(tmp_path))
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    assert run.name.startswith("htse_maze-")
    assert list((run / "wandb").glob("offline-run-*")), "--wandb logs offline into the run directory"
    config = json.loads((run / "config.json").read_text())
    assert config["env"] == "maze"
    summary = json.loads((run / "summary.json").read_text())
    assert all(" | " in route for route in summary["routes"]), "MAZE route names, one per agent"
    assert len(summary["reached_goal"]) == 4 and {"data", "embedding", "collect", "update"} <= set(
        summary["seconds"]
    )
    assert "best_trajectories.png" in assert_show(run)["figures"]


TINY_BASELINE = [
    "--num-agents", "4", "--envs-per-agent", "2", "--steps-per-iteration", "100",
    "--eval-interval", "2", "--checkpoint-interval", "2", "--no-progress",
]  # fmt: skip


def test_dvd_ppo_runs_end_to_end_and_resumes(tmp_path):
    result = run_recipe(
        "dvd_ppo.py", *TINY_BASELINE, "--adaptive-lambda", "--iterations", "4", "--runs", str(tmp_path)
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    assert run.name.startswith("dvd_ppo_point-")
    for name in ["config.json", "metrics.csv", "eval.csv", "summary.json", "checkpoints/last.pt", "zoo.pt"]:
        assert (run / name).exists(), name
    assert {p.name for p in (run / "figures").iterdir()} == {
        "best_trajectories.png", "reward_curves.png", "timeline.png"
    }  # fmt: skip
    header = (run / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"train/dvd_lambda", "train/log_det", "train/kernel_mean", "train/loss_diversity"} <= set(header)
    summary = json.loads((run / "summary.json").read_text())
    assert set(summary["final"]) >= {"median_return", "success_rate", "routes", "qd_score", "vendi_score"}
    assert summary["selection"].startswith("none") and sum(summary["lambda_arms_played"].values()) == 4

    config = json.loads((run / "config.json").read_text())
    config["iterations"] = 6
    (run / "config.json").write_text(json.dumps(config))
    result = run_recipe("dvd_ppo.py", "--resume", str(run))
    assert result.returncode == 0, result.stderr[-3000:]
    iterations = [int(line.split(",")[0]) for line in (run / "metrics.csv").read_text().splitlines()[1:]]
    assert iterations == [1, 2, 3, 4, 5, 6]
    assert sum(json.loads((run / "summary.json").read_text())["lambda_arms_played"].values()) == 6


def test_qd_ppo_maze_runs_end_to_end_with_a_selection_every_iteration(tmp_path):
    result = run_recipe(
        "qd_ppo.py",
        *TINY_BASELINE,
        "--env",
        "maze",
        "--iterations",
        "3",
        "--anneal-lr",
        "--runs",
        str(tmp_path),
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    assert run.name.startswith("qd_ppo_maze-")
    assert {p.name for p in (run / "figures").iterdir()} == {
        "best_trajectories.png", "reward_curves.png", "selection_snapshots.png", "timeline.png"
    }  # fmt: skip
    selections = json.loads((run / "selections.json").read_text())
    assert [s["iteration"] for s in selections] == [1, 2, 3]
    for s in selections:
        assert sorted(s["kept"] + s["mutated"]) == [0, 1, 2, 3]
        assert sorted(s["quality"] + s["diversity"]) == [0, 1, 2, 3] and len(s["diversity"]) == 2
    assert selections[-1]["pool_size"] == 12
    assert len((run / "selections.csv").read_text().splitlines()) == 1 + 3
    summary = json.loads((run / "summary.json").read_text())
    assert summary["selection"].startswith("Pareto") and summary["selections"] == 3
    assert all(" | " in route for route in summary["routes"]), "MAZE route names, one per agent"
    assert len(summary["reached_goal"]) == 4 and {"collect", "update", "selection", "total"} <= set(
        summary["seconds"]
    )
    with open(run / "metrics.csv") as f:
        lrs = [float(row["train/lr"]) for row in csv.DictReader(f)]
    assert lrs == pytest.approx([3e-4, 2e-4, 1e-4])  # --anneal-lr: linearly over the 3 iterations
    assert "best_trajectories.png" in assert_show(run)["figures"]


def test_baseline_recipes_refuse_bad_config(tmp_path):
    result = run_recipe("dvd_ppo.py", "--dvd-lambda", "-1", "--runs", str(tmp_path))
    assert result.returncode != 0 and "dvd_lambda" in result.stderr
    from torchrl_htse.baselines.qd import QDConfig
    from torchrl_htse.experiment import parse_config

    with pytest.raises((SystemExit, ValueError), match="novelty_k"):
        parse_config(QDConfig, ["--novelty-k", "0", "--runs", str(tmp_path)]).validate()


def test_htse_intersection_runs_end_to_end_and_resumes(tmp_path):
    tiny = [*TINY_HTSE, "--data-frames", "3200", "--steps-per-iteration", "40"]
    result = run_recipe("htse_intersection.py", *tiny, "--iterations", "3", "--runs", str(tmp_path))
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    assert run.name.startswith("htse_intersection-")
    config = json.loads((run / "config.json").read_text())
    assert config["env"] == "intersection" and config["window"] == 30 and config["selection_interval"] == 2
    figures = {p.name for p in (run / "figures").iterdir()}
    assert {"reward_curves.png", "speeds.png"} <= figures and "best_trajectories.png" not in figures
    summary = json.loads((run / "summary.json").read_text())
    assert {f"style_{name}.png" for name in summary["routes"]} == figures - {
        "reward_curves.png",
        "speeds.png",
        "timeline.png",
    }
    assert (
        set(summary["routes"]) <= {"rush", "wait", "cruise", "collision", "stall"}
        and len(summary["routes"]) == 4
    )
    assert {"collision_rate", "success_rate", "routes", "vendi_score"} <= set(summary["final"])
    assert "qd_score" not in summary["final"], "no arena on the intersection"
    assert "select/style_stall" in (run / "selections.csv").read_text().splitlines()[0]
    assert "speeds.png" in assert_show(run)["figures"]

    # resume with a longer budget: training goes on from iteration 3, the earlier stages are not redone
    config["iterations"] = 5
    (run / "config.json").write_text(json.dumps(config))
    data_rows = (run / "data.csv").read_text()
    result = run_recipe("htse_intersection.py", "--resume", str(run))
    assert result.returncode == 0, result.stderr[-3000:]
    iterations = [int(line.split(",")[0]) for line in (run / "metrics.csv").read_text().splitlines()[1:]]
    assert iterations == [1, 2, 3, 4, 5]
    assert (run / "data.csv").read_text() == data_rows
    assert [s["iteration"] for s in json.loads((run / "selections.json").read_text())] == [2, 4]


def test_recipes_refuse_an_unknown_task_at_once_and_write_nothing(tmp_path):
    result = run_recipe("dvd_ppo.py", "--env", "moon", "--runs", str(tmp_path))  # the command line says why
    assert result.returncode != 0 and "env must be a registered task" in result.stderr, result.stderr
    from torchrl_htse.baselines.qd import QDConfig
    from torchrl_htse.experiment import parse_config
    from torchrl_htse.htse import HTSEConfig

    with pytest.raises((SystemExit, ValueError), match="env must be a registered task"):
        parse_config(HTSEConfig, ["--env", "moon", "--runs", str(tmp_path)]).validate()
    with pytest.raises((SystemExit, ValueError), match="position_key"):
        parse_config(QDConfig, ["--env", "gym:PointMaze_UMaze-v3", "--runs", str(tmp_path)]).validate()
    assert not tmp_path.exists() or not any(tmp_path.iterdir()), "no run directory for a rejected config"


#: a gymnasium-robotics maze that nobody here wrote, as a user brings it
POINT_MAZE = [
    "--env", "gym:PointMaze_UMaze-v3", "--position-key", "achieved_goal", "--success-key", "success",
    "--gym-kwargs", '{"continuing_task": false, "reward_type": "dense"}', "--max-steps", "100",
]  # fmt: skip


def assert_finite_summary(run: Path) -> dict:
    summary = json.loads((run / "summary.json").read_text())
    values = [v for v in summary["final"].values() if isinstance(v, float | int)]
    assert values and all(v == v and abs(v) != float("inf") for v in values), summary["final"]
    assert summary["task"] == "gym:PointMaze_UMaze-v3"
    return summary


def test_htse_runs_on_a_gymnasium_maze(tmp_path):
    tiny = [*TINY_HTSE, "--data-frames", "2000", "--data-envs", "4", "--steps-per-iteration", "50"]
    args = [*POINT_MAZE, *tiny, "--iterations", "4", "--final-iterations", "0", "--selection-interval", "2"]
    result = run_recipe("htse_point.py", *args, "--runs", str(tmp_path))
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    assert run.name.startswith("htse_gym-PointMaze_UMaze-v3-")
    summary = assert_finite_summary(run)
    assert {"success_rate", "coverage", "qd_score", "vendi_score"} <= set(summary["final"])
    assert "routes" not in summary["final"], "the maze brings no route classes"
    assert [s["iteration"] for s in json.loads((run / "selections.json").read_text())] == [2]
    assert {"best_trajectories.png", "reward_curves.png", "selection_snapshots.png"} <= {
        p.name for p in (run / "figures").iterdir()
    }


@pytest.mark.parametrize("script", ["dvd_ppo.py", "qd_ppo.py"])
def test_baselines_run_on_a_gymnasium_maze(tmp_path, script):
    args = [*POINT_MAZE, *TINY_BASELINE, "--steps-per-iteration", "50", "--iterations", "2"]
    result = run_recipe(script, *args, "--runs", str(tmp_path))
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    summary = assert_finite_summary(run)
    assert "success_rate" in summary["final"]
    if script == "qd_ppo.py":
        assert [s["iteration"] for s in json.loads((run / "selections.json").read_text())] == [1, 2]


TINY_BASELINE_INTERSECTION = [
    *TINY_BASELINE, "--env", "intersection", "--steps-per-iteration", "40", "--iterations", "2"
]  # fmt: skip


def test_qd_ppo_runs_on_the_intersection(tmp_path):
    result = run_recipe("qd_ppo.py", *TINY_BASELINE_INTERSECTION, "--runs", str(tmp_path))
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    assert run.name.startswith("qd_ppo_intersection-")
    assert [s["iteration"] for s in json.loads((run / "selections.json").read_text())] == [1, 2]
    summary = json.loads((run / "summary.json").read_text())
    assert {"collision_rate", "style_rush", "style_wait"} <= set(summary["final"])
    assert "speeds.png" in {p.name for p in (run / "figures").iterdir()}


def test_dvd_ppo_runs_on_the_intersection(tmp_path):
    result = run_recipe("dvd_ppo.py", *TINY_BASELINE_INTERSECTION, "--runs", str(tmp_path))
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    assert run.name.startswith("dvd_ppo_intersection-")
    assert "collision_rate" in json.loads((run / "summary.json").read_text())["final"]


@pytest.mark.slow
def test_default_htse_point_run_solves_point(tmp_path):
    """``python recipes/htse_point.py`` with its defaults (about 10 minutes on 2 cores): at least half the
    agents reach the goal, and among them both ways round the wall."""
    result = run_recipe("htse_point.py", "--runs", str(tmp_path), "--no-progress", timeout=3600)
    assert result.returncode == 0, result.stderr[-3000:]
    (run,) = tmp_path.iterdir()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["final"]["success_rate"] >= 0.5, summary["final_returns"]
    assert summary["final"]["routes_successful"] == 2, summary["routes"]
