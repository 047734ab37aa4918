"""What a comparison runs: each method's recipe, flags and budget."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from torchrl_htse.comparison import METHOD_SETTINGS, METHODS, comparison_specs, htse_budget
from torchrl_htse.experiment import parse_config
from torchrl_htse.htse import HTSEConfig


def test_htse_paper_is_the_htse_recipe_without_the_added_mechanisms(monkeypatch):
    budget = htse_budget("maze")
    specs = comparison_specs(
        "maze", 1, METHODS, {m: budget for m in METHODS}, Path("out"), recipes=Path("recipes")
    )
    by_method = {spec.name.removesuffix(" seed 0"): spec for spec in specs}
    assert list(by_method) == ["HTSE", "HTSE-paper", "DvD-PPO", "QD-PPO", "MAP-Elites"]
    assert by_method["HTSE"].script == by_method["HTSE-paper"].script == Path("recipes/htse_point.py")
    paper = by_method["HTSE-paper"]
    assert paper.folder.parts[-3:] == ("runs", "HTSE-paper", "seed0")
    assert paper.expect == {**budget, **METHOD_SETTINGS["HTSE-paper"]}, "a resumed run is checked for them"

    # the flags give the recipe's config the paper's method; HTSE keeps MAZE's defaults
    configs = {}
    for method in ("HTSE", "HTSE-paper"):
        monkeypatch.setattr(sys, "argv", ["htse_point.py", *by_method[method].args])
        configs[method] = parse_config(HTSEConfig)
    fields = ("elitist", "final_recall", "hold_coef", "keep_successful", "final_iterations")
    assert {f: getattr(configs["HTSE"], f) for f in fields} == {
        "elitist": True, "final_recall": True, "hold_coef": 10.0, "keep_successful": True, "final_iterations": 0,
    }  # fmt: skip
    assert {f: getattr(configs["HTSE-paper"], f) for f in fields} == METHOD_SETTINGS["HTSE-paper"]
    assert configs["HTSE-paper"].iterations == configs["HTSE"].iterations == budget["iterations"]


def test_a_method_outside_the_comparison_is_refused():
    with pytest.raises(ValueError, match=r"methods: \['HTSE-2'\] are not methods of a comparison"):
        comparison_specs("point", 1, ["HTSE-2"], {}, Path("out"), recipes=Path("recipes"))


def test_map_elites_takes_the_shared_budget_and_runs_where_the_task_has_a_descriptor_box(monkeypatch):
    from torchrl_htse.baselines.map_elites import MapElitesConfig
    from torchrl_htse.comparison import SHARED_FIELDS, default_methods
    from torchrl_htse.tasks import resolve_task

    shared = {k: v for k, v in htse_budget("ant_omni").items() if k in SHARED_FIELDS}
    (spec,) = comparison_specs(
        "ant_omni", 1, ["MAP-Elites"], {"MAP-Elites": shared}, Path("out"), recipes=Path("recipes")
    )
    assert spec.script == Path("recipes/map_elites.py") and spec.folder.parts[-2:] == ("MAP-Elites", "seed0")
    monkeypatch.setattr(sys, "argv", ["map_elites.py", *spec.args])
    cfg = parse_config(MapElitesConfig)
    assert {k: getattr(cfg, k) for k in SHARED_FIELDS} == shared
    ppo_frames = (
        shared["iterations"] * shared["num_agents"] * shared["envs_per_agent"] * shared["steps_per_iteration"]
    )
    assert cfg.frame_budget == ppo_frames, "the PPO methods' frames"
    assert default_methods(resolve_task("ant_omni")) == list(METHODS)
    assert default_methods(resolve_task("intersection")) == [m for m in METHODS if m != "MAP-Elites"]
