"""Shared test set-up."""

from __future__ import annotations

import os

# MuJoCo picks its GL backend when first imported: without a screen, render offscreen (videos in tests)
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"

# Under pytest-xdist (``make test`` runs one worker per core) each worker and the recipes it starts keep to
# their share of the cores: OMP_NUM_THREADS is what torch, OpenMP and the library's thread defaults read.
if "PYTEST_XDIST_WORKER_COUNT" in os.environ and "OMP_NUM_THREADS" not in os.environ:
    from torchrl_htse._cores import usable_cores

    _workers = int(os.environ["PYTEST_XDIST_WORKER_COUNT"])
    os.environ["OMP_NUM_THREADS"] = str(max(1, usable_cores() // _workers))

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import ROOT, TINY_COMPARISON, TINY_METHODS


@pytest.fixture(autouse=True, scope="session")
def one_torch_thread():
    """Run torch on one thread: the physics and vmapped populations slow down several-fold otherwise on few cores."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def sumo_is_released():
    """The test must leave the process without a running SUMO simulation (libsumo allows one per process)."""
    import libsumo

    assert not libsumo.isLoaded(), "a previous test left SUMO running"
    yield
    loaded = libsumo.isLoaded()
    if loaded:
        libsumo.close()
    assert not loaded, "the test left SUMO running"


@pytest.fixture(scope="session")
def ray_address():
    """One local Ray cluster for every test that asks for it (the tests of ``xdist_group("ray")``): its address,
    for drivers in other processes too."""
    import ray

    context = ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield context.address_info["gcs_address"]
    ray.shutdown()


@pytest.fixture(scope="session")
def tiny_point_comparison(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    """``benchmarks/compare.py`` on POINT, two seeds of HTSE, DvD-PPO and QD-PPO two at a time with
    ``helpers.TINY_COMPARISON``, made once: its out-dir and the finished process. Read it only (a test that
    writes into it works on a copy).

    tests/benchmarks/test_compare.py checks the comparison; tests/study/test_backends.py checks the same DvD-PPO
    seeds run on Ray against it (both are of ``xdist_group("ray")``, so one worker makes it)."""
    out = tmp_path_factory.mktemp("tiny_point_comparison") / "compare_point"
    result = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "compare.py"), "--seeds", "2", "--jobs", "2", "--out-dir",
         str(out), *TINY_COMPARISON, *TINY_METHODS],
        capture_output=True, text=True, timeout=600, check=False, cwd=ROOT,
    )  # fmt: skip
    return out, result


@pytest.fixture(scope="session")
def tiny_dvd_run(tmp_path_factory) -> Path:
    """A finished run directory of recipes/dvd_ppo.py on POINT with a tiny budget, made once (about 2 s): 3 agents,
    2 iterations, an evaluation with kept agents at each, its checkpoints and ``zoo.pt``. Read it only; a test that
    writes into a run takes ``dvd_run``."""
    from helpers import load_recipe

    recipe = load_recipe("dvd_ppo")
    runs = tmp_path_factory.mktemp("tiny_dvd_run")
    recipe.main(
        recipe.Config(
            num_agents=3,
            envs_per_agent=1,
            steps_per_iteration=20,
            iterations=2,
            eval_interval=1,
            checkpoint_interval=1,
            runs=runs,
            progress=False,
        )
    )
    (run,) = runs.iterdir()
    return run


@pytest.fixture
def dvd_run(tiny_dvd_run, tmp_path) -> Path:
    """A copy of ``tiny_dvd_run`` of the test's own, under ``tmp_path/runs``."""
    return Path(shutil.copytree(tiny_dvd_run, tmp_path / "runs" / tiny_dvd_run.name))
