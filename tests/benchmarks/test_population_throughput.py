"""benchmarks/population_throughput.py runs end to end with tiny sizes and writes its JSON."""

from __future__ import annotations

import json
import subprocess
import sys

from helpers import ROOT


def test_throughput_benchmark_smoke_run(tmp_path):
    """The benchmark script runs end to end and writes its JSON (tiny sizes)."""
    script = ROOT / "benchmarks" / "population_throughput.py"
    output = tmp_path / "population_throughput.json"
    subprocess.run([sys.executable, str(script), "--quick", "--output", str(output)], check=True, timeout=300)
    rows = json.loads(output.read_text())["rows"]
    assert [row["num_agents"] for row in rows] == [1, 2]
    assert all(row["population_collector"] > 0 and row["ppo_epoch_vectorised_s"] > 0 for row in rows)
