"""RunSpec and Study (torchrl_htse.study._spec): what they refuse at construction."""

from __future__ import annotations

from pathlib import Path

import pytest

from torchrl_htse.study import RunSpec, Study

SCRIPT = Path("recipes/dvd_ppo.py")


def test_run_spec_refuses_flags_given_as_one_string_instead_of_splitting_its_characters(tmp_path):
    with pytest.raises(ValueError, match=r"^args must be a sequence of flags, e\.g\. \('--seed', '0'\)"):
        RunSpec("seed 0", SCRIPT, tmp_path / "a", args="--seed 0")
    assert RunSpec("seed 0", SCRIPT, tmp_path / "a", args=["--seed", 0]).args == ("--seed", "0")
    with pytest.raises(ValueError, match=r"^name must be a non-empty string, got None"):
        RunSpec(None, SCRIPT, tmp_path / "a")


def test_study_refuses_runs_that_are_not_run_specs(tmp_path):
    spec = RunSpec("seed 0", SCRIPT, tmp_path / "a")
    with pytest.raises(ValueError, match=r"^runs must be a sequence of RunSpec, got RunSpec"):
        Study(spec, root=tmp_path)
    with pytest.raises(ValueError, match=r"^runs must be a sequence of RunSpec, it holds str"):
        Study([spec, "recipes/qd_ppo.py"], root=tmp_path)
