"""Writing a benchmark's results: one JSON file with the rows and what they were measured on."""

from __future__ import annotations

import json
import platform
from pathlib import Path
from typing import Any

import torch


def write_results(path: Path, benchmark: str, rows: Any, **settings: Any) -> Path:
    """Write ``rows`` with the benchmark's name, its settings and the machine's description to ``path``."""
    payload = {
        "benchmark": benchmark,
        **settings,
        "torch_threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(),
        },
        "results": rows,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {path}")
    return path
