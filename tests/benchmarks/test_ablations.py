"""benchmarks/ablations.py end to end: two variants, one seed, a tiny budget (the tests against HTSE need two
seeds a side: ``ablation_markdown``'s doctest)."""

from __future__ import annotations

import json

from helpers import TINY_COMPARISON as TINY
from test_compare import run_script, table_cells


def test_ablations_run_each_variant_and_test_it_against_htse(tmp_path):
    out = tmp_path / "ablations_point"
    args = ["--seeds", "1", "--variants", "HTSE", "random-K", "--jobs", "2", "--out-dir", str(out), *TINY]
    result = run_script("ablations.py", *args)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    rows = table_cells(out)
    assert list(rows) == ["HTSE", "random-K"] and all(cells[0] == "1" for cells in rows.values())
    configs = [json.loads(p.read_text()) for p in sorted(out.glob("runs/random-K/seed*/*/config.json"))]
    assert [c["selection"] for c in configs] == ["random"] and configs[0]["iterations"] == 2
    assert (
        "top_return" not in (out / "table.md").read_text()
        and "random-K: selection = random" in (out / "table.md").read_text()
    )
    payload = json.loads((out / "ablations.json").read_text())
    assert [r["method"] for r in payload["results"]] == ["HTSE", "random-K"] and payload["tests"] == []
    assert payload["variants"]["random-K"] == {"selection": "random"}
    again = run_script("ablations.py", *args)
    assert again.returncode == 0 and again.stdout.count("done already") == 2, again.stdout
