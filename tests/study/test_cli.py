"""The study flags (torchrl_htse.study._cli): --jobs, --ray, --num-cpus, --retries, and what they refuse."""

from __future__ import annotations

import argparse

import pytest

from torchrl_htse.study import add_study_arguments, backend_from_args


def backend(*argv: str):
    return backend_from_args(add_study_arguments(argparse.ArgumentParser()).parse_args(list(argv)))


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        (("--retries", "-1"), r"^--retries must be an int >= 0, got -1"),
        (("--ray", "--num-cpus", "inf"), r"^num_cpus must be a finite float > 0, got inf"),
        (("--ray", ""), r"^address must be None \(a local cluster\) or a cluster's address"),
    ],
)
def test_bad_flags_fail_before_any_run_naming_the_flag(argv, match):
    with pytest.raises(ValueError, match=match):
        backend(*argv)
