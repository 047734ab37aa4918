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
