"""Smoke tests: every recipe runs end to end as a subprocess with a tiny budget."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_recipe(script: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "recipes" / script), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
        cwd=ROOT,
    )


def test_envs_demo_writes_a_run_directory(tmp_path):
    result = run_recipe("envs_demo.py", "--random-walkers", "16", "--runs", str(tmp_path))
    assert result.returncode == 0, result.stderr
    (run,) = tmp_path.iterdir()
    assert json.loads((run / "config.json").read_text())["random_walkers"] == 16
    summary = json.loads((run / "summary.json").read_text())
    assert summary["point"]["round above"]["success_rate"] == 1.0
    assert summary["point"]["straight at goal"]["success_rate"] == 0.0
    assert len((run / "metrics.csv").read_text().splitlines()) == 1 + 9
    assert len(list((run / "figures").glob("*.png"))) == 9


def test_recipe_help_lists_fields():
    result = run_recipe("envs_demo.py", "--help")
    assert result.returncode == 0 and "--random-walkers" in result.stdout
