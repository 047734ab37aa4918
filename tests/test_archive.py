"""torchrl_htse.archive: the metrics' archive as a pyribs archive (numbers, cells, heatmaps), and the optional extra."""

from __future__ import annotations

import ast
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import torchrl_htse
from torchrl_htse.archive import archive_scores, cvt_archive, grid_archive, require_ribs
from torchrl_htse.experiment._rundir import read_json
from torchrl_htse.metrics import cell_archive_scores, grid_archive_scores, nearest_cells
from torchrl_htse.zoo import load_population, zoo_archive

KEYS = ("coverage", "qd_score", "normalized_qd_score", "max_return")


def test_the_archive_of_a_run_gives_the_metrics_it_logged(tiny_dvd_run):
    """A real run: pyribs' stats of its zoo's archive are the coverage, QD-score and best return in summary.json."""
    logged = read_json(tiny_dvd_run / "summary.json")["final"]
    archive = zoo_archive(load_population(tiny_dvd_run / "zoo.pt"))
    scores = archive_scores(archive)
    assert type(archive).__name__ == "GridArchive" and archive.qd_score_offset < min(
        archive.data("objective")
    )
    for key in KEYS:
        assert scores[key] == pytest.approx(logged[key], rel=1e-9, abs=1e-9), key


def test_grid_archive_puts_every_agent_in_the_metrics_cell_even_on_cell_borders():
    """Cell borders and float32 positions near them: pyribs and metrics.grid_cells agree (grid_archive checks each
    agent's cell); the scores agree with grid_archive_scores."""
    generator = torch.Generator().manual_seed(0)
    borders = torch.linspace(-1.0, 1.0, 11)  # every border of a 10-cell axis over [-1, 1]
    xy = torch.cartesian_prod(borders, borders)
    near = xy.to(torch.float32) + torch.randn(xy.shape, generator=generator) * 1e-7
    final = torch.cat(
        [xy, near.double(), torch.rand(200, 2, generator=generator, dtype=torch.float64) * 3 - 1.5]
    )
    returns = -torch.rand(final.shape[0], generator=generator, dtype=torch.float64) * 100
    archive = grid_archive(final, returns, (-1, 1, -1, 1), cells=(10, 10), offset=-100.0)
    expected = grid_archive_scores(final, returns, (-1, 1, -1, 1), cells=(10, 10), offset=-100.0)
    scores = archive_scores(archive)
    assert scores["coverage"] == expected["coverage"] == 1.0
    assert scores["qd_score"] == pytest.approx(expected["qd_score"], rel=1e-12)
    assert scores["max_return"] == returns.max().item()


def test_cvt_archive_for_a_three_dimensional_behaviour_agrees_with_the_nearest_centroids():
    behaviours = torch.rand(40, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    returns = -torch.arange(40.0, dtype=torch.float64)
    archive = cvt_archive(behaviours, returns, [(0.0, 1.0)] * 3, cells=16, offset=-50.0)
    centroids = torch.from_numpy(archive.centroids)
    expected = cell_archive_scores(nearest_cells(behaviours, centroids), returns, 16, offset=-50.0)
    scores = archive_scores(archive)
    assert type(archive).__name__ == "CVTArchive" and 0 < scores["coverage"] <= 1
    assert scores["coverage"] == expected["coverage"]
    assert scores["qd_score"] == pytest.approx(expected["qd_score"], rel=1e-12)


def test_without_pyribs_the_archive_says_which_extra_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ribs", None)  # `import ribs` raises ImportError
    with pytest.raises(ImportError, match=r"grid_archive needs pyribs .*pip install torchrl_htse\[qd\]"):
        grid_archive(torch.zeros(1, 2), torch.zeros(1), (0, 1, 0, 1), offset=-1.0)
    with pytest.raises(ImportError, match=r"\[qd\]"):
        require_ribs()


def test_the_library_imports_pyribs_only_inside_the_functions_that_need_it():
    """Without the extra, `import torchrl_htse...` and the recipes work: no module imports ribs at its top level."""
    root = Path(torchrl_htse.__file__).parent
    for path in root.rglob("*.py"):
        for node in ast.parse(path.read_text()).body:
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            assert not any(n == "ribs" or n.startswith("ribs.") for n in names), path


def test_zoo_export_format_ribs_writes_an_archive_a_pyribs_user_loads(tiny_dvd_run, tmp_path, capsys):
    from torchrl_htse.zoo import main

    main(["export", str(tiny_dvd_run / "zoo.pt"), "--format", "ribs", "--out", str(tmp_path / "a.pkl")])
    assert "qd_score" in capsys.readouterr().out
    with open(tmp_path / "a.pkl", "rb") as f:
        archive = pickle.load(f)
    zoo = load_population(tiny_dvd_run / "zoo.pt")
    best = archive.data(["solution", "objective", "agent"])
    i = int(np.argmax(best["objective"]))
    agent = zoo.agents[int(best["agent"][i])]
    assert best["objective"][i] == pytest.approx(max(a.return_ for a in zoo.agents))
    parameters = torch.nn.utils.parameters_to_vector(agent.net.parameters()).detach().double().numpy()
    assert np.array_equal(best["solution"][i], parameters), "the solution is the agent's policy, flattened"


def test_show_archive_writes_the_heatmap_of_a_run_and_of_two_side_by_side(tiny_dvd_run, tmp_path, capsys):
    from torchrl_htse.show import main

    main([str(tiny_dvd_run), "--archive", "--out", str(tmp_path / "one")])
    printed = capsys.readouterr().out
    assert (tmp_path / "one" / "archive.png").stat().st_size > 0 and "logged in summary.json" in printed
    main(["--compare", str(tiny_dvd_run), str(tiny_dvd_run / "zoo.pt"), "--archive", "--out", str(tmp_path)])
    assert (tmp_path / "compare_archive.png").stat().st_size > 0
