"""benchmarks/sweep.py end to end: each cell's runs in their folders, the mean over seeds, a rerun that
skips finished runs, a typo refused."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from helpers import ROOT

from torchrl_htse._cores import usable_cores

# pytest-xdist (make test): in the group of the Ray studies (tests/study/test_backends.py), as before the split
pytestmark = pytest.mark.xdist_group("ray")


#: a stand-in recipe: writes config.json and a summary whose median_return is seed * gae_lambda
FAKE_RECIPE = """
import argparse, json, os, pathlib
parser = argparse.ArgumentParser()
for flag in ("--env", "--seed", "--gae-lambda", "--runs", "--resume"):
    parser.add_argument(flag)
parser.add_argument("--no-progress", action="store_true")
args = parser.parse_args()
run = pathlib.Path(args.runs) / "fake-20260101-000000"
run.mkdir(parents=True)
config = {"env": args.env, "seed": int(args.seed), "gae_lambda": float(args.gae_lambda)}
(run / "config.json").write_text(json.dumps(config))
final = {"median_return": config["seed"] * config["gae_lambda"], "routes": 1}
summary = {"final": final, "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
(run / "summary.json").write_text(json.dumps(summary))
"""


def run_sweep(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "sweep.py"), *args, "--no-progress"],
        capture_output=True, text=True, timeout=120, check=False, cwd=ROOT,
    )  # fmt: skip


def test_a_sweep_writes_each_cell_in_its_folder_and_the_mean_over_seeds(tmp_path):
    recipe = tmp_path / "fake_recipe.py"
    recipe.write_text(FAKE_RECIPE)
    out = tmp_path / "sweep"
    args = (
        str(recipe),
        "--grid",
        "gae_lambda=0.5,1.0",
        "--seeds",
        "1",
        "3",
        "--env",
        "maze",
        "--out-dir",
        str(out),
    )
    result = run_sweep(*args, "--jobs", "2")
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    for cell in ("gae_lambda=0.5", "gae_lambda=1.0"):
        for seed in (1, 3):
            config = json.loads(next((out / "runs" / cell / f"seed{seed}").glob("*/config.json")).read_text())
            assert config == {"env": "maze", "seed": seed, "gae_lambda": float(cell.split("=")[1])}
            summary = json.loads(
                next((out / "runs" / cell / f"seed{seed}").glob("*/summary.json")).read_text()
            )
            # two jobs at a time: each run's gradient steps get half the cores
            assert summary["omp_num_threads"] == os.environ.get(
                "OMP_NUM_THREADS", str(max(1, usable_cores() // 2))
            )
    rows = json.loads((out / "sweep.json").read_text())["results"]
    assert [row["cell"] for row in rows] == ["gae_lambda=1.0", "gae_lambda=0.5"]  # best median_return first
    assert [row["metrics"]["median_return"]["mean"] for row in rows] == [2.0, 1.0]
    assert rows[0]["seeds"] == [1, 3] and rows[0]["fields"] == {"gae_lambda": "1.0"}
    assert "| gae_lambda | seeds | median_return | routes |" in (out / "sweep.md").read_text()

    again = run_sweep(*args)
    assert again.returncode == 0 and again.stdout.count("done already") == 4, again.stdout
    typo = run_sweep(str(recipe), "--grid", "gae_lamda=0.9", "--out-dir", str(out))
    assert typo.returncode != 0 and "['gae_lamda'] are not flags" in typo.stderr, typo.stderr
