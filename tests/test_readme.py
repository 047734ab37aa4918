"""The Python examples in README.md and docs/*.md run as they are written."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
BLOCKS = [
    (page, i, code)
    for page in PAGES
    for i, code in enumerate(re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S))
]


@pytest.mark.parametrize(
    ("page", "index", "code"), BLOCKS, ids=[f"{p.relative_to(ROOT)}:{i}" for p, i, _ in BLOCKS]
)
def test_examples_run(page, index, code):
    exec(compile(code, str(page), "exec"), {"__name__": f"example_{page.stem}_{index}"})


def test_readme_has_examples_and_is_a_front_page():
    text = README.read_text()
    assert sum(1 for p, _, _ in BLOCKS if p == README) >= 2
    assert len(text.splitlines()) <= 150, "the README is the front page; the long explanations live in docs/"
    for link in re.findall(r"\]\(((?:docs/|CONTRIBUTING)[^)#]*)\)", text):
        assert (ROOT / link).exists(), link
    picture = re.search(r'<img src="([^"]+)"', text).group(1)
    assert (ROOT / picture).exists(), picture


def test_the_docs_site_builds_without_warnings(tmp_path):
    """``mkdocs build --strict``: every page in the navigation, no broken link or anchor (the site CI builds)."""
    import subprocess
    import sys

    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        capture_output=True, text=True, timeout=300, check=False, cwd=ROOT,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    built = {p.parent.name for p in (tmp_path / "site").glob("*/index.html")}
    assert {p.stem for p in (ROOT / "docs").glob("*.md")} - {"index"} <= built, (
        "a page for every file of docs/"
    )


def test_a_broken_docs_link_fails_the_build(tmp_path):
    """The strict build is a real check: a page linking to a page that is not there does not build."""
    import shutil
    import subprocess
    import sys

    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "mkdocs.yml", tmp_path / "mkdocs.yml")
    (tmp_path / "docs" / "index.md").write_text("# x\n\nSee [the missing page](missing.md).\n")
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        capture_output=True, text=True, timeout=300, check=False, cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode != 0 and "missing.md" in result.stdout + result.stderr


def test_the_benchmark_pages_are_generated_from_their_results(tmp_path):
    """Every ``benchmarks/results/*.json`` has its generated page, up to date, and the docs include it."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from _results import write_page

    included = "".join(p.read_text() for p in (ROOT / "docs").glob("*.md"))
    for result in sorted((ROOT / "benchmarks" / "results").glob("*.json")):
        page = ROOT / "docs" / "generated" / f"{result.stem}.md"
        assert page.exists(), f"{page.name}: run python benchmarks/_results.py"
        assert write_page(result, tmp_path).read_text() == page.read_text(), f"{page.name} is stale"
        assert f'--8<-- "generated/{result.stem}.md"' in included, f"no page includes {page.name}"
