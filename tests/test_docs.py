"""The README and the handbook: short, buildable, and every link in them resolves.

The handbook is built by Sphinx exactly as the README prints (``-W --keep-going -n``): a
warning of any kind (a broken link, a page outside the toctree, a bad directive) fails.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
SPHINX = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-n", "-q", "-b", "html"]
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def _code_blocks(text: str) -> list[str]:
    return re.findall(r"^```sh\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)


def test_the_readme_is_short() -> None:
    assert len(README.read_text().splitlines()) <= 200


def test_the_readme_opens_with_the_two_commands() -> None:
    first, second = _code_blocks(README.read_text())[:2]
    assert first.strip() == (
        "python3 -m venv .venv && .venv/bin/pip install -q -e '.[dev]' && .venv/bin/roverd demo"
    )
    assert "python3 -m venv .venv && .venv/bin/pip install -q -e '.[dev]'" in second
    assert second.strip().endswith("&& .venv/bin/pytest")


def test_the_readmes_links_resolve() -> None:
    links = [m for m in LINK.findall(README.read_text()) if "://" not in m]
    assert len(links) >= 10  # the handbook's map is there
    assert [link for link in links if not (ROOT / link).exists()] == []


def _build(source: Path, out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*SPHINX, str(source), str(out)], capture_output=True, text=True, timeout=300, check=False
    )


def test_the_handbook_builds_strictly(tmp_path: Path) -> None:
    result = _build(ROOT / "docs", tmp_path / "html")
    assert result.returncode == 0, result.stdout + result.stderr
    pages = {p.stem for p in (ROOT / "docs").glob("*.md")}
    built = {p.stem for p in (tmp_path / "html").glob("*.html")}
    assert pages <= built


@pytest.mark.parametrize(
    ("page", "why"),
    [
        ("See [the missing page](nowhere.md).\n", "a link to a page that does not exist"),
        ("See [a section](index.md#no-such-heading).\n", "a link to a missing heading"),
    ],
)
def test_a_broken_handbook_fails_the_build(tmp_path: Path, page: str, why: str) -> None:
    source = tmp_path / "docs"
    shutil.copytree(ROOT / "docs", source)
    (source / "getting-started.md").write_text(
        (source / "getting-started.md").read_text() + "\n" + page
    )
    result = _build(source, tmp_path / "html")
    assert result.returncode != 0, why


def test_a_page_outside_the_toctree_fails_the_build(tmp_path: Path) -> None:
    source = tmp_path / "docs"
    shutil.copytree(ROOT / "docs", source)
    (source / "orphan.md").write_text("# Orphan\n\nNot in any toctree.\n")
    assert _build(source, tmp_path / "html").returncode != 0
