"""Studies on Ray: the same numbers as sequential runs, a killed worker resumed, a failing run reported.

One local Ray cluster (2 CPUs) serves the module; ``benchmarks/compare.py --ray ADDRESS`` connects to it as
a second driver would to any running cluster."""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import ROOT, TINY_BUDGET

from torchrl_htse.study import RayBackend, RunSpec, Study, run_study

# pytest-xdist (make test): one local Ray cluster at a time on the machine
pytestmark = pytest.mark.xdist_group("ray")


DVD = ROOT / "recipes" / "dvd_ppo.py"


#: the DvD-PPO part of the tiny comparison (helpers.TINY_COMPARISON without the HTSE-only flags)
TINY = TINY_BUDGET


def run_compare(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "compare.py"), "--methods", "DvD-PPO", "--no-progress", *args],
        capture_output=True, text=True, timeout=300, check=False, cwd=ROOT,
    )  # fmt: skip


def final(folder: Path) -> dict:
    (summary,) = folder.glob("*/summary.json")
    return json.loads(summary.read_text())["final"]


def layout(out: Path) -> set[str]:
    """Every file under ``out/runs/DvD-PPO``, the run directory's time stamp taken out."""
    folder = out / "runs" / "DvD-PPO"
    return {re.sub(r"-\d{8}-\d{6}[^/]*", "-<time>", str(p.relative_to(out))) for p in folder.rglob("*")}


@pytest.fixture(scope="module")
def sequential(tiny_point_comparison) -> Path:
    """Two seeds of DvD-PPO (beside HTSE and QD-PPO) through benchmarks/compare.py on this machine's processes."""
    out, result = tiny_point_comparison
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    return out


def test_a_comparison_on_ray_gives_the_numbers_and_folders_of_the_sequential_one(
    tmp_path, ray_address, sequential
):
    out = tmp_path / "ray"
    result = run_compare("--seeds", "2", "--ray", ray_address, "--out-dir", str(out), *TINY)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    assert result.stdout.count(": running dvd_ppo.py") == 2 and result.stdout.count(": finished in") == 2
    for seed in (0, 1):
        folder = f"runs/DvD-PPO/seed{seed}"
        assert final(out / folder) == final(sequential / folder), seed
    assert layout(out) == layout(sequential)
    assert "up to 2 runs at a time on the same cores" in (out / "table.md").read_text()
    ray_row, sequential_row = (
        next(r for r in json.loads((o / "compare.json").read_text())["results"] if r["method"] == "DvD-PPO")
        for o in (out, sequential)
    )
    for key in ("median_return", "success_rate", "qd_score", "vendi_score", "total_frames"):
        assert ray_row[key] == sequential_row[key], key


def recipe_process(folder: Path) -> int | None:
    """The pid of the recipe process that writes under ``folder``, if one runs."""
    for proc in Path("/proc").iterdir():
        try:
            command = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if (
            proc.name.isdigit()
            and str(DVD).encode() in command
            and any(str(folder).encode() in c for c in command)
        ):
            return int(proc.name)
    return None


def parent_of(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])


def kill_worker_after_first_checkpoint(folder: Path, killed: dict) -> None:
    """SIGKILL the Ray worker that runs the recipe under ``folder`` once the recipe has checkpointed."""
    deadline = time.monotonic() + 600  # a loaded machine can take minutes to start a recipe
    while time.monotonic() < deadline and not list(folder.glob("*/checkpoints/last.pt")):
        time.sleep(0.02)
    recipe = recipe_process(folder)
    if recipe is None:
        return
    worker = parent_of(recipe)
    killed.update(recipe=recipe, worker=worker, worker_command=Path(f"/proc/{worker}/cmdline").read_bytes())
    os.kill(worker, signal.SIGKILL)


@pytest.fixture(scope="module")
def broken_study(tmp_path_factory, ray_address, sequential):
    """A study on Ray whose first run loses its worker mid-run and whose second has a bad flag."""
    out = tmp_path_factory.mktemp("broken")
    killed_run = RunSpec("killed", DVD, out / "killed", args=("--env", "point", "--seed", "0", *TINY))
    bad_flag = RunSpec("bad flag", DVD, out / "bad", args=("--seed", "1", "--no-such-flag", "3", *TINY))
    killed: dict = {}
    killer = threading.Thread(target=kill_worker_after_first_checkpoint, args=(killed_run.folder, killed))
    killer.start()
    lines = io.StringIO()
    with contextlib.redirect_stdout(lines):
        report = run_study(
            Study([killed_run, bad_flag], root=ROOT), RayBackend(num_cpus=1), retries=2, progress=False
        )
    killer.join()
    return {"report": report, "killed": killed, "lines": lines.getvalue(), "sequential": sequential}


def test_a_killed_worker_is_retried_and_its_run_resumes_to_the_unbroken_result(broken_study):
    killed = broken_study["killed"]
    assert killed, "the run finished before its worker could be killed"
    assert b"ray" in killed["worker_command"].lower(), "the recipe's parent is the Ray worker"
    result = broken_study["report"].results[0]
    assert result.status == "finished" and result.attempts == 2, result
    assert "died" in result.errors[0].lower() or "crash" in result.errors[0].lower(), result.errors[0]
    assert not Path(f"/proc/{killed['recipe']}").exists() or recipe_process(result.spec.folder) is None
    attempts = [
        line
        for line in (result.spec.folder / "log.txt").read_text().splitlines()
        if line.startswith("## attempt")
    ]
    assert len(attempts) == 2 and "--resume" not in attempts[0] and "--resume" in attempts[1], attempts
    assert "killed: resuming dvd_ppo.py (attempt 2)" in broken_study["lines"]
    # resumed from its checkpoint, it ends exactly where the unbroken sequential seed-0 run did
    assert final(result.spec.folder) == final(broken_study["sequential"] / "runs" / "DvD-PPO" / "seed0")


def test_a_failing_run_is_reported_after_its_retries_and_the_others_finish(broken_study):
    report, lines = broken_study["report"], broken_study["lines"]
    (failed,) = report.failed
    assert failed.spec.name == "bad flag" and failed.attempts == 3 and failed.run_dir is None
    assert all("no-such-flag" in error and "exited with code" in error for error in failed.errors)
    assert "retrying from its checkpoint (1/2)" in lines and "retrying from its checkpoint (2/2)" in lines
    assert "bad flag: FAILED after 3 attempts" in lines
    assert "study: 1/2 runs done, 1 failed" in lines
    assert report.results[0].status == "finished"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_cpus": "2"}, r"^num_cpus must be a finite float > 0, got '2'"),
        ({"local_cpus": 2.5}, r"^local_cpus must be a positive int or None, got 2\.5"),
        ({"address": 6379}, r"^address must be None \(a local cluster\) or a cluster's address"),
        ({"address": "10.0.0.1:6379", "local_cpus": 2}, r"^local_cpus is for a local cluster"),
    ],
)
def test_ray_backend_refuses_bad_arguments_without_starting_ray(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RayBackend(**kwargs)
