"""benchmarks/publish_runs.py: run folders are published stripped to what the tables and pages read, without
the paths of the checkout they were made in; a stripped comparison gives the same tables as the full one."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from helpers import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
from publish_runs import markdown_pages, publish, published, published_selections, strip

from torchrl_htse.study import RunSpec

#: what every method's run directory keeps (the figure aside)
KEPT = {"config.json", "summary.json", "eval.csv", "timeline.csv", "selections.json", "selections.csv"}
#: what it leaves out
DROPPED = {
    "metrics.csv",
    "embedding.csv",
    "zoo.pt",
    "figures/reward_curves.png",
    "figures/selection_snapshots.png",
    "figures/timeline.png",
    "show/video.gif",
    "show/agents.csv",
}


def _events(htse: bool) -> list[dict]:
    """Two selections of two agents as HTSE's meta controller or QD-PPO's Pareto selection records them."""
    if htse:
        return [
            {
                "iteration": 2, "kept": [0], "mutated": [1], "returns": [-30.0, -140.0],
                "embeddings": [[0.1, 0.2], [0.3, 0.4]], "route_classes": [1, 0], "log_det": -1.5,
                "new_z": {"1": [0.5, -0.5]}, "restored": {}, "elite_returns": [-30.0],
            },
            {
                "iteration": 4, "kept": [0, 1], "mutated": [], "returns": [-35.0, -40.0],
                "embeddings": [[0.1, 0.3], [0.2, 0.4]], "route_classes": [1, 1], "log_det": -2.5,
                "new_z": {}, "restored": {"1": [2, 0]}, "elite_returns": [-35.0, -40.0], "recall": True,
            },
        ]  # fmt: skip
    return [
        {
            "iteration": i, "selected": [0, 3], "kept": [0], "mutated": [1], "replacements": [[1, 3]],
            "returns": [-30.0 - i, -140.0], "novelty": [0.1, 0.2], "pool_size": 2 + i, "quality": [0], "diversity": [1],
        }
        for i in (1, 2, 3, 4)
    ]  # fmt: skip


def make_run(
    seed_dir: Path, recipe: str, seed: int, *, htse: bool, figure: str = "best_trajectories.png"
) -> Path:
    """A finished run of two agents with every file a recipe writes, as ``compare.py`` lays it out."""
    run = seed_dir / f"{recipe}-20260101-00000{seed}"
    config = {
        "env": "point", "seed": seed, "num_agents": 2, "envs_per_agent": 2, "steps_per_iteration": 10,
        "iterations": 4, "eval_interval": 2, **({"selection_interval": 2, "final_recall": True} if htse else {}),
    }  # fmt: skip
    success = 0.5 * (seed % 2) + (0.25 if htse else 0.0)
    final = {
        "median_return": -50.0 - 10 * seed, "success_rate": success, "routes": 2.0, "routes_successful": 1.0 + seed % 2,
        "qd_score": 100.0 + seed + htse, "coverage": 0.04, "vendi_score": 1.5 + 0.1 * seed,
    }  # fmt: skip
    summary = {
        "final": final, "wall_time_s": 10.0 + seed, "routes": ["above", "below"], "reached_goal": [True, seed == 1],
        "commit": "abc1234", "run_dir": str(run),
    }  # fmt: skip
    files = {
        "config.json": json.dumps(config, indent=2),
        "summary.json": json.dumps(summary, indent=2),
        "eval.csv": "iteration,eval/median_return,eval/success_rate,eval/return_agent0,eval/return_agent1,post/success_rate\n"
        + "".join(
            f"{i},{-100.0 + 10 * i + seed},{success},{-90.0 + i},{-110.0 + i},{success}\n" for i in (2, 4)
        ),
        "timeline.csv": "iteration,phase,agent,return,success,route,born,origin,kept_at,z\n"
        "2,eval,0,-30.0,1,above,0,initial,,0\n2,eval,1,-140.0,0,,0,initial,,1\n"
        "2,post,0,-30.0,1,above,0,initial,2,0\n2,post,1,-150.0,0,,2,mutated,,2\n"
        "4,eval,0,-35.0,1,above,0,initial,2,0\n4,eval,1,-40.0,1,below,2,mutated,,2\n",
        "selections.json": json.dumps(_events(htse), indent=2),
        "selections.csv": "iteration,select/kept,select/mutated\n2,1.0,1.0\n4,2.0,0.0\n",
        "metrics.csv": "iteration,train/loss\n1,0.5\n2,0.4\n",
        "embedding.csv": "step,loss\n1,2.0\n",
        "show/agents.csv": "agent,return\n0,-35.0\n",
    }
    if htse:
        files["data.csv"] = "iteration,frames\n1,320\n2,320\n"
    for name, text in files.items():
        (run / name).parent.mkdir(parents=True, exist_ok=True)
        (run / name).write_text(text)
    for name in (figure, "reward_curves.png", "selection_snapshots.png", "timeline.png"):
        (run / "figures").mkdir(exist_ok=True)
        plt.imsave(run / "figures" / name, np.full((4, 6, 3), (seed + 1) / 4))  # a figure compare.py can read
    for name in ("zoo.pt", "show/video.gif", "checkpoints/last.pt", "checkpoints/agents/2.pt"):
        (run / name).parent.mkdir(parents=True, exist_ok=True)
        (run / name).write_bytes(b"weights")
    (seed_dir / "log.txt").write_text("## attempt 1\n")
    (seed_dir / "wall_time.json").write_text(json.dumps({"wall_time_s": 12.0 + seed}) + "\n")
    return run


def make_comparison(out: Path, seeds: int = 2) -> Path:
    """A finished ``compare.py`` folder: every method, ``seeds`` seeds; the intersection's figure for QD-PPO."""
    for method, recipe in (("HTSE", "htse_point"), ("DvD-PPO", "dvd_ppo_point"), ("QD-PPO", "qd_ppo_point")):
        for seed in range(seeds):
            figure = "speeds.png" if method == "QD-PPO" else "best_trajectories.png"
            make_run(
                out / "runs" / method / f"seed{seed}", recipe, seed, htse=method == "HTSE", figure=figure
            )
    return out


def files(folder: Path) -> set[str]:
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}


def test_runs_made_in_another_checkout_name_only_their_new_place(tmp_path):
    checkout = tmp_path / "other_checkout"  # e.g. a git worktree at the commit the runs measure
    subprocess.run(["git", "init", "-q", str(checkout)], check=True)
    source = checkout / "out" / "sweep"
    run = source / "runs" / "seed0" / "dvd_ppo_point-1"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.pt").write_bytes(b"weights")
    (run / "config.json").write_text(json.dumps({"runs": "out/sweep/runs/seed0"}))
    (run / "summary.json").write_text(json.dumps({"run_dir": "out/sweep/runs/seed0/dvd_ppo_point-1"}))
    (source / "runs" / "seed0" / "log.txt").write_text(
        f"## attempt 1: {sys.executable} {checkout}/recipes/dvd_ppo.py --runs out/sweep/runs/seed0\n"
        f'  File "{checkout}/torchrl_htse/x.py", line 3\n'
        f'  File "{sys.base_prefix}/lib/json/__init__.py", line 1\n'
    )
    dest = tmp_path / "published"
    written = publish(source.resolve(), dest)

    assert not any("checkpoints" in p.parts for p in written), "no checkpoints"
    log = (dest / "runs" / "seed0" / "log.txt").read_text()
    assert f"python recipes/dvd_ppo.py --runs {dest}/runs/seed0" in log
    assert 'File "torchrl_htse/x.py"' in log and 'File "<python>/lib/json/__init__.py"' in log
    assert str(checkout) not in log and sys.executable not in log
    summary = json.loads((dest / "runs" / "seed0" / "dvd_ppo_point-1" / "summary.json").read_text())
    assert summary["run_dir"] == f"{dest}/runs/seed0/dvd_ppo_point-1"


def test_a_published_run_keeps_what_the_tables_read_and_nothing_else(tmp_path):
    source = make_comparison(tmp_path / "compare_point", seeds=1)
    (source / "jobs.json").write_text('{"jobs": 2}\n')
    dest = tmp_path / "published"
    written = publish(source, dest)

    assert set(written) == {dest / name for name in files(dest)}
    htse = "runs/HTSE/seed0/htse_point-20260101-000000"
    assert files(dest / htse) == KEPT | {"data.csv", "figures/best_trajectories.png"}
    assert files(dest / "runs/DvD-PPO/seed0/dvd_ppo_point-20260101-000000") == KEPT | {
        "figures/best_trajectories.png"
    }
    assert files(dest / "runs/QD-PPO/seed0/qd_ppo_point-20260101-000000") == KEPT | {"figures/speeds.png"}
    assert not any(name.endswith(tuple(DROPPED)) or "checkpoints" in name for name in files(dest))
    # outside the run directories everything comes along: the seed's log and wall time, the comparison's own
    assert {"jobs.json", "runs/HTSE/seed0/log.txt", "runs/HTSE/seed0/wall_time.json"} <= files(dest)
    for name in ("config.json", "eval.csv", "timeline.csv", "figures/best_trajectories.png"):
        assert (dest / htse / name).read_bytes() == (source / htse / name).read_bytes(), name
    assert json.loads((dest / htse / "summary.json").read_text())["run_dir"] == f"{dest}/{htse}"

    # selections.json: the slots and single numbers of each event, one event to a line; HTSE's returns too
    text = (dest / htse / "selections.json").read_text()
    events = json.loads(text)
    assert len(text.splitlines()) == 2 + len(events) == 4
    assert events == [
        {"iteration": 2, "kept": [0], "mutated": [1], "returns": [-30.0, -140.0], "log_det": -1.5, "restored": {}},
        {"iteration": 4, "kept": [0, 1], "mutated": [], "returns": [-35.0, -40.0], "log_det": -2.5,
         "restored": {"1": [2, 0]}, "recall": True},
    ]  # fmt: skip
    qd = json.loads((dest / "runs/QD-PPO/seed0/qd_ppo_point-20260101-000000/selections.json").read_text())
    assert qd == [{"iteration": i, "kept": [0], "mutated": [1], "pool_size": 2 + i} for i in (1, 2, 3, 4)]

    # a zoo on request (a page shows a video of it), and the other figures never
    again = tmp_path / "with_zoo"
    publish(source, again, keep_zoo=True)
    assert files(again) - files(dest) == {f"runs/{m}/seed0/{r}-20260101-000000/zoo.pt" for m, r in (("HTSE", "htse_point"), ("DvD-PPO", "dvd_ppo_point"), ("QD-PPO", "qd_ppo_point"))}  # fmt: skip


def test_a_run_keeps_its_timeline_figure_where_it_has_no_other(tmp_path):
    run = make_run(tmp_path / "runs" / "seed100", "htse_maze", 0, htse=True)
    (run / "figures" / "best_trajectories.png").unlink()
    assert published(run, Path("figures/timeline.png"), pages=[])
    assert not published(run, Path("figures/reward_curves.png"), pages=[])
    assert not published(run, Path("zoo.pt"), pages=[]) and published(
        run, Path("zoo.pt"), keep_zoo=True, pages=[]
    )


def test_without_figures_a_run_keeps_its_tables_inputs_and_no_figure(tmp_path):
    run = make_run(tmp_path / "runs" / "seed100", "htse_maze", 0, htse=True)
    assert published(run, Path("figures/best_trajectories.png"), pages=[])
    assert not published(run, Path("figures/best_trajectories.png"), figures=False, pages=[])
    assert all(published(run, Path(name), figures=False, pages=[]) for name in ("eval.csv", "timeline.csv"))


def test_a_map_elites_run_keeps_its_elites_and_heatmap_and_not_their_parameters(tmp_path):
    run = tmp_path / "map_elites_ant_omni-20260101-000000"
    (run / "figures").mkdir(parents=True)
    for name in (
        "config.json",
        "summary.json",
        "archive.csv",
        "archive.pkl",
        "metrics.csv",
        "figures/archive.png",
    ):
        (run / name).write_text("x")
    kept = {name for name in ("archive.csv", "archive.pkl", "metrics.csv", "figures/archive.png") if published(run, Path(name), pages=[])}  # fmt: skip
    assert kept == {"archive.csv", "figures/archive.png"}


def test_a_file_that_a_page_names_is_kept():
    run = ROOT / "benchmarks" / "results" / "x" / "htse_point-1"  # a published run, not made: names only
    page = ROOT / "docs" / "page.md"
    for text in (
        "`benchmarks/results/x/htse_point-1/zoo.pt`",
        "[video](../benchmarks/results/x/htse_point-1/zoo.pt)",
    ):
        assert published(run, Path("zoo.pt"), pages=[(page, text)]), text
    index = ROOT / "benchmarks" / "results" / "x" / "README.md"  # from the page's own folder
    assert published(run, Path("show/video.gif"), pages=[(index, "![agents](htse_point-1/show/video.gif)")])
    assert not published(run, Path("zoo.pt"), pages=[(page, "`benchmarks/results/x/htse_point-1/`")]), (
        "a folder"
    )


def test_stripping_in_place_leaves_what_publish_writes_and_a_second_strip_changes_nothing(tmp_path):
    source = make_comparison(tmp_path / "source", seeds=1)
    published_copy = tmp_path / "published"
    publish(source, published_copy)
    in_place = tmp_path / "in_place"
    shutil.copytree(source, in_place)
    removed = strip(in_place)

    assert files(in_place) == files(published_copy)
    assert {p.relative_to(in_place).as_posix().split("/", 4)[-1] for p in removed} >= DROPPED | {
        "checkpoints/last.pt"
    }
    for name in files(in_place):
        if not name.endswith("summary.json"):  # its run_dir names where the copy is
            assert (in_place / name).read_bytes() == (published_copy / name).read_bytes(), name
    before = {name: (in_place / name).read_bytes() for name in files(in_place)}
    assert strip(in_place) == []
    assert {name: (in_place / name).read_bytes() for name in files(in_place)} == before
    assert not list(in_place.rglob("checkpoints")) and not list(in_place.rglob("show")), (
        "no empty folders left"
    )


def test_a_stripped_comparison_gives_the_same_tables_and_figures(tmp_path, monkeypatch):
    import compare

    source = make_comparison(tmp_path / "full" / "c")
    stripped = tmp_path / "stripped" / "c"
    publish(source, stripped)
    for out in (source, stripped):
        monkeypatch.chdir(out.parent)  # the same relative --out-dir: the same command in compare.json
        compare.main(["--env", "point", "--table-only", "--out-dir", "c"])

    outputs = files(source) - {name for name in files(source) if name.startswith("runs/")}
    assert {"table.md", "compare.json", "median_agent_curve.png", "best5_trajectories.png"} <= outputs
    for name in outputs:
        assert (stripped / name).read_bytes() == (source / name).read_bytes(), name

    # and the benchmarks that read selections and timelines: selection_flow.py (HTSE's returns) and
    # route_retention.py (the timeline, the selections' iterations)
    import route_retention
    import selection_flow

    htse = "runs/HTSE/seed1/htse_point-20260101-000001"
    flows = [selection_flow.selection_flow(selection_flow.load_events(root / htse), -70.0) for root in (source, stripped)]  # fmt: skip
    assert flows[0] == flows[1] and flows[0]["selections"] == 2 and flows[0]["successful_kept"] == 3
    assert route_retention.run_row(source / htse) == route_retention.run_row(stripped / htse)


def test_the_published_results_hold_only_what_publish_keeps():
    """Every run directory committed under ``benchmarks/results`` is stripped: ``publish_runs.py --strip``
    would change nothing."""
    listed = subprocess.run(
        ["git", "ls-files", "benchmarks/results"], cwd=ROOT, capture_output=True, text=True, check=False
    )
    if listed.returncode != 0 or not listed.stdout:
        pytest.skip("not a git checkout")
    tracked = [ROOT / name for name in listed.stdout.splitlines() if (ROOT / name).is_file()]
    runs = {path.parent for path in tracked if path.name == "config.json" and "checkpoints" not in path.parts}
    pages = markdown_pages()
    extra = []
    for path in tracked:
        run = next((parent for parent in path.parents if parent in runs), None)
        if run is None:
            continue
        relative = path.relative_to(run)
        if not published(run, relative, pages=pages):
            extra.append(str(path.relative_to(ROOT)))
        elif relative == Path("selections.json"):
            text = path.read_text()
            assert published_selections(text, run) == text, (
                f"{path.relative_to(ROOT)}: run publish_runs.py --strip"
            )
    assert not extra, f"not published (python benchmarks/publish_runs.py --strip FOLDER): {extra[:10]}"


def test_a_study_in_progress_keeps_its_finished_runs_and_a_rerun_skips_only_those(tmp_path):
    source = make_comparison(tmp_path / "study", seeds=2)
    started = source / "runs" / "HTSE" / "seed1"
    next(started.glob("htse_point-*/summary.json")).unlink()  # seed 1 has checkpoints but no summary yet
    dest = tmp_path / "published"
    written = publish(source, dest, finished_only=True)

    assert not (dest / "runs" / "HTSE" / "seed1").exists(), (
        "the unfinished run and its attempts' records stay out"
    )
    assert (dest / "runs" / "HTSE" / "seed0" / "wall_time.json").exists()
    publish(source, tmp_path / "everything")
    everything = files(tmp_path / "everything")
    assert (
        files(dest)
        == {f for f in everything if not f.startswith("runs/HTSE/seed1/")}
        == {p.relative_to(dest).as_posix() for p in written}
    )
    finished = [
        RunSpec(f"{m} {s}", ROOT / "recipes" / "htse.py", dest / "runs" / m / f"seed{s}").finished() is not None
        for m in ("HTSE", "DvD-PPO") for s in (0, 1)
    ]  # fmt: skip
    assert finished == [True, False, True, True]
    assert (source / "runs" / "HTSE" / "seed1").exists(), "the source is left as it was"
