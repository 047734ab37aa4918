"""HTSEConfig: validation names the field; selections stop before the final iterations."""

from __future__ import annotations

import pytest

from torchrl_htse.htse import HTSEConfig


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("env", "moon"),
        ("num_agents", 1),
        ("iterations", 0),
        ("lr", 0.0),
        ("gamma", 1.5),
        ("gae_lambda", 1.01),
        ("wandb_mode", "cloud"),
        ("theta", 1.0),
        ("num_keep", 10),
        ("embedding_batch", 2),
        ("window", 0),
        ("final_iterations", -1),
        ("final_iterations", 300),
        ("final_iterations", 2.5),
        ("final_recall", True),  # without elitist selection there is nothing to recall
        ("lr", float("inf")),
        ("exploration_scale", 0.0),
        ("window", 200),  # POINT's episodes are 200 steps
        ("alpha", -1.0),
        ("selection", "best"),
        ("data_policy", "uniform"),
        ("max_steps", 10),  # a gym:<id> option on a registered task
        ("gym_kwargs", '{"a": 1}'),
        ("seed", -1),
        ("train_threads", 0),
        ("keep_successful", "yes"),
        ("hold_kept", 1),
        ("hold_first_episode", "on"),
    ],
)
def test_config_validation_names_the_field(field, value):
    cfg = HTSEConfig(**{field: value})
    with pytest.raises(ValueError, match=field):
        cfg.validate()


def test_selections_stop_before_the_final_iterations():
    cfg = HTSEConfig(iterations=500, selection_interval=50)
    assert [i for i in range(1, 501) if cfg.selects_after(i)] == list(range(50, 500, 50)), (
        "none after the last"
    )
    cfg = HTSEConfig(iterations=500, selection_interval=50, final_iterations=200)
    assert [i for i in range(1, 501) if cfg.selects_after(i)] == [50, 100, 150, 200, 250]
    cfg = HTSEConfig(iterations=500, selection_interval=50, final_iterations=199)
    assert [i for i in range(1, 501) if cfg.selects_after(i)][-1] == 300
    cfg = HTSEConfig(iterations=500, selection_interval=50, final_iterations=None)  # one interval
    assert [i for i in range(1, 501) if cfg.selects_after(i)][-1] == 400
    cfg = HTSEConfig(iterations=40, selection_interval=50, final_iterations=None)
    cfg.validate()  # shorter than an interval: valid, and no selection
    assert not any(cfg.selects_after(i) for i in range(1, 41))


def test_the_ablations_are_settings():
    cfg = HTSEConfig(alpha=0.0, selection="top_return", data_policy="random")
    cfg.validate()  # no contrastive term, no DPP, no novelty search: all allowed
    assert HTSEConfig().selection == "dpp" and HTSEConfig().data_policy == "novelty"
