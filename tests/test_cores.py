"""The cores a run may use and OpenMP's waiting policy: every thread count the library picks comes from them."""

from __future__ import annotations

import os

import pytest

from torchrl_htse import _cores
from torchrl_htse._cores import THREADS_ENV, affinity_cores, usable_cores
from torchrl_htse.envs._rollout import default_nthread
from torchrl_htse.experiment import RecipeRun
from torchrl_htse.htse import HTSEConfig


class FakeClock:
    """Machine-wide busy seconds, this process's seconds and the time, moved by hand."""

    def __init__(self, monkeypatch):
        self.now, self.busy, self.own = 0.0, 0.0, 0.0
        monkeypatch.setattr(_cores.time, "monotonic", lambda: self.now)
        monkeypatch.setattr(_cores.time, "sleep", self.sleep)
        monkeypatch.setattr(_cores, "_busy_seconds", lambda: self.busy)
        monkeypatch.setattr(_cores, "_own_seconds", lambda: self.own)

    def sleep(self, seconds: float) -> None:  # the first window is waited out idle: the others keep going
        self.advance(seconds, own_cores=0.0, other_cores=self.others_while_asleep)

    others_while_asleep = 0.0

    def advance(self, seconds: float, own_cores: float, other_cores: float) -> None:
        self.now += seconds
        self.own += own_cores * seconds
        self.busy += (own_cores + other_cores) * seconds


def test_a_gradient_step_takes_the_cores_other_processes_leave_free(monkeypatch):
    monkeypatch.setenv(THREADS_ENV, "4")
    monkeypatch.setattr(_cores, "affinity_cores", lambda: 4)
    clock = FakeClock(monkeypatch)
    share = _cores.CoreShare(min_interval=0.25)
    clock.advance(1.0, own_cores=2.0, other_cores=0.0)  # alone, busy on two threads of its own
    assert share.threads(4) == 4 and share.threads(2) == 2
    clock.advance(1.0, own_cores=1.0, other_cores=1.0)  # another run took a core
    assert share.threads(4) == 3
    clock.advance(1.0, own_cores=1.0, other_cores=3.6)  # the machine is full: one thread, never none
    assert share.threads(4) == 1
    clock.advance(0.1, own_cores=1.0, other_cores=0.0)  # too short a window: the last estimate holds
    assert share.threads(4) == 1
    clock.advance(0.5, own_cores=1.0, other_cores=0.0)
    assert share.threads(4) == 4, "the others stopped"


def test_the_first_step_waits_for_a_measurement_instead_of_starting_on_busy_cores(monkeypatch):
    monkeypatch.setenv(THREADS_ENV, "2")
    monkeypatch.setattr(_cores, "affinity_cores", lambda: 2)
    clock = FakeClock(monkeypatch)
    clock.others_while_asleep = 1.0  # another run holds a core
    share = _cores.CoreShare(min_interval=0.25)
    clock.advance(0.05, own_cores=1.0, other_cores=1.0)
    assert share.threads(2) == 1 and clock.now == pytest.approx(0.25)
    assert share.threads(1) == 1


def test_without_proc_stat_the_wanted_threads_are_taken(monkeypatch):
    monkeypatch.setattr(_cores, "_busy_seconds", lambda: None)
    assert _cores.CoreShare().threads(3) == 3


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


def test_a_runs_gradient_steps_follow_the_share_unless_train_threads_is_set(tmp_path, monkeypatch):
    import torch

    monkeypatch.setattr(_cores.CoreShare, "threads", lambda self, wanted: 1)  # another process holds a core
    seen = {}
    for fixed in (None, 2):
        run = RecipeRun(HTSEConfig(train_threads=fixed, runs=tmp_path, progress=False), "htse")
        for _ in range(3):
            with run.timed("update", threads=2):
                seen.setdefault(fixed, []).append(torch.get_num_threads())
        assert run.threads_used == {"update": {seen[fixed][0]: 3}}
        run.close()
    assert seen == {None: [1, 1, 1], 2: [2, 2, 2]}, "an explicit train_threads is kept as it is"
