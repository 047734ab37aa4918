"""benchmarks/publish_runs.py: run folders made in another checkout are published without its paths or checkpoints."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from publish_runs import publish  # noqa: E402


def test_runs_made_in_another_checkout_name_only_their_new_place(tmp_path):
    checkout = tmp_path / "other_checkout"  # e.g. a git worktree at the commit the runs measure
    subprocess.run(["git", "init", "-q", str(checkout)], check=True)
    source = checkout / "out" / "sweep"
    run = source / "runs" / "seed0" / "dvd_ppo_point-1"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "last.pt").write_bytes(b"weights")
    (run / "config.json").write_text(json.dumps({"runs": "out/sweep/runs/seed0"}))
    (run / "summary.json").write_text(json.dumps({"run_dir": "out/sweep/runs/seed0/dvd_ppo_point-1"}))
    (source / "runs" / "seed0" / "log.txt").write_text(
        f"## attempt 1: {sys.executable} {checkout}/recipes/dvd_ppo.py --runs out/sweep/runs/seed0\n"
        f'  File "{checkout}/torchrl_htse/x.py", line 3\n'
        f'  File "{sys.base_prefix}/lib/json/__init__.py", line 1\n'
    )
    dest = tmp_path / "published"
    written = publish(source.resolve(), dest)

    assert not any("checkpoints" in p.parts for p in written), "no checkpoints"
    log = (dest / "runs" / "seed0" / "log.txt").read_text()
    assert f"python recipes/dvd_ppo.py --runs {dest}/runs/seed0" in log
    assert 'File "torchrl_htse/x.py"' in log and 'File "<python>/lib/json/__init__.py"' in log
    assert str(checkout) not in log and sys.executable not in log
    summary = json.loads((dest / "runs" / "seed0" / "dvd_ppo_point-1" / "summary.json").read_text())
    assert summary["run_dir"] == f"{dest}/runs/seed0/dvd_ppo_point-1"
