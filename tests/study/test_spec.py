"""RunSpec and Study (torchrl_htse.study._spec): what they refuse at construction."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from torchrl_htse.study import ABSENT, RunSpec, Study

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


def test_a_run_made_before_a_field_existed_is_refused_saying_so(tmp_path):
    run = tmp_path / "a" / "htse_point-20260101-000000"
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"seed": 0, "hold_coef": 0.0, "selection": None}))
    spec = RunSpec(
        "seed 0", SCRIPT, tmp_path / "a", expect={"seed": 0, "keep_successful": False, "selection": None}
    )
    assert spec.conflicts() == {"keep_successful": (ABSENT, False)}, (
        "a saved null is a value, not a missing field"
    )
    with pytest.raises(
        ValueError, match=r"keep_successful.*not in the run's config: made before the recipe had"
    ):
        Study([spec], root=tmp_path).check()
    assert RunSpec("seed 0", SCRIPT, tmp_path / "a", expect={"seed": 0}).conflicts() == {}
