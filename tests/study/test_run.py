"""run_study (torchrl_htse.study._run): what it refuses before it starts a run."""

from __future__ import annotations

from pathlib import Path

import pytest

from torchrl_htse.study import RunSpec, Study, run_study


def test_run_study_refuses_a_backend_that_is_not_one(tmp_path):
    study = Study([RunSpec("seed 0", Path("recipes/dvd_ppo.py"), tmp_path / "a")], root=tmp_path)
    with pytest.raises(ValueError, match=r"^backend must be a Backend \(LocalBackend, RayBackend .*got str"):
        run_study(study, backend="ray", progress=False)
    assert not (tmp_path / "a").exists(), "nothing ran"
