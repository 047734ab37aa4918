"""The cores a run may use and OpenMP's waiting policy: every thread count the library picks comes from them."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from torchrl_htse._cores import THREADS_ENV, affinity_cores, usable_cores
from torchrl_htse.envs._simulator import default_nthread
from torchrl_htse.experiment import RecipeRun
from torchrl_htse.htse import HTSEConfig


def policy_after(code: str, **env: str) -> str:
    """``OMP_WAIT_POLICY`` (and what ``code`` prints) in a fresh interpreter with ``env`` set."""
    clean = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    result = subprocess.run(
        [sys.executable, "-c", code + "\nimport os; print(os.environ.get('OMP_WAIT_POLICY'))"],
        capture_output=True, text=True, timeout=120, check=True, env={**clean, **env},
    )  # fmt: skip
    return result.stdout.split()[-1]


def test_importing_the_library_before_torch_makes_idle_openmp_threads_sleep():
    assert policy_after("import torchrl_htse") == "PASSIVE"
    assert policy_after("import torchrl_htse", OMP_WAIT_POLICY="active") == "active", (
        "the user's choice stays"
    )
    # too late once torch is loaded: nothing is claimed that would not take effect
    assert policy_after("import torch, torchrl_htse") == "None"


def test_usable_cores_takes_the_librarys_variable_then_openmps_and_never_more_than_the_affinity_mask(
    monkeypatch,
):
    cores = affinity_cores()
    monkeypatch.delenv(THREADS_ENV, raising=False)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert usable_cores() == cores
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert usable_cores() == 1
    monkeypatch.setenv(THREADS_ENV, str(cores))
    assert usable_cores() == cores, "TORCHRL_HTSE_THREADS comes first"
    monkeypatch.setenv(THREADS_ENV, str(cores + 64))
    assert usable_cores() == cores, "never more than the process may use"
    for bad in ("0", "-2", "two", ""):
        monkeypatch.setenv(THREADS_ENV, bad)
        assert usable_cores() == 1, f"{bad!r} is ignored, OMP_NUM_THREADS counts"


def test_mujocos_threads_follow_the_usable_cores(monkeypatch):
    monkeypatch.setenv(THREADS_ENV, "1")
    assert default_nthread(4096) == 1
    assert default_nthread(16) == 1
    monkeypatch.setenv(THREADS_ENV, "2")
    assert default_nthread(4096) == min(2, affinity_cores())


def test_a_runs_threads_cap_its_thread_counts_while_it_lasts(tmp_path, monkeypatch):
    monkeypatch.delenv(THREADS_ENV, raising=False)
    cfg = HTSEConfig(threads=1, runs=tmp_path, progress=False)
    assert cfg.training_threads() == 1
    with RecipeRun(cfg, "htse"):
        assert os.environ[THREADS_ENV] == "1" and usable_cores() == 1
        assert default_nthread(4096) == 1
    assert THREADS_ENV not in os.environ, "restored when the run ends"
    monkeypatch.setenv(THREADS_ENV, "7")
    with RecipeRun(HTSEConfig(threads=1, runs=tmp_path, progress=False), "htse"):
        assert os.environ[THREADS_ENV] == "1"
    assert os.environ[THREADS_ENV] == "7"


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_threads_must_be_a_positive_int(bad, tmp_path):
    with pytest.raises(ValueError, match="threads must be a positive int or None"):
        HTSEConfig(threads=bad, runs=tmp_path).validate()
