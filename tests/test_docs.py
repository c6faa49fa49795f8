"""The README and the docs site: their result tables are the committed results, the README is short, the docs build."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

from sb3_softconstraint.tools.benchmark.report import TABLE_BLOCK, pages_with_tables, sync_tables

ROOT = Path(__file__).resolve().parents[1]

#: a summary row quoting one method of a results folder:
#: | task | steps | mean +- std (runs) | IQM [95% CI] | k of n | paper Table 1 | `results/<folder>` |
SUMMARY_ROW = re.compile(r"^\| (?P<task>[^|]+?) \|.*\| `results/(?P<folder>[^`/]+)` \|$", re.M)


def default_pages() -> list[Path]:
    """README.md and every page of docs/ (what ``benchmark tables`` refills when run from the repository root)."""
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def pages() -> list[Path]:
    return pages_with_tables([str(path) for path in default_pages()])


def cells(row: str) -> list[str]:
    return [cell.strip() for cell in row.strip().strip("|").split("|")]


def seed_sections(folder: str) -> dict[str, list[list[str]]]:
    """The method rows of every section of ``results/<folder>/seeds.md``, in their (mean-ranked) order."""
    text = (ROOT / "results" / folder / "seeds.md").read_text()
    sections = {}
    for block in text.split("### ")[1:]:
        heading, body = block.split("\n", 1)
        rows = [line for line in body.splitlines() if line.startswith("| ") and not line.startswith("| method ")]
        sections[heading.strip()] = [cells(row) for row in rows]
    return sections


def test_pages_are_found_from_the_repository_root(monkeypatch):
    monkeypatch.chdir(ROOT)
    assert sorted(Path(page).resolve() for page in pages_with_tables([])) == sorted(default_pages())


def test_every_table_block_is_the_committed_results():
    """Each ``<!-- seeds: PATH :: HEADING -->`` block equals that section of the seeds.md it names, unedited."""
    stale = [str(page.relative_to(ROOT)) for page in pages() if sync_tables(page.read_text(), page.parent) != page.read_text()]
    assert not stale, f"result tables differ from the committed results in {stale}: run `sb3-softcon benchmark tables`"


def test_the_docs_quote_the_result_tables():
    in_docs = sum(len(TABLE_BLOCK.findall(page.read_text())) for page in pages() if "docs" in page.relative_to(ROOT).parts)
    assert in_docs >= 10
    for page in pages():
        text = page.read_text()
        # every block names an existing seeds.md relative to its page
        for match in TABLE_BLOCK.finditer(text):
            assert (page.parent / match.group("path")).is_file(), f"{page.relative_to(ROOT)}: {match.group('path')}"


def test_summary_rows_are_the_committed_results():
    """Each row ending in `results/<folder>` quotes one method's mean, IQM, paper value and rank from that seeds.md."""
    checked = 0
    for page in pages():
        for match in SUMMARY_ROW.finditer(page.read_text()):
            task, _, mean, iqm, rank, paper, _ = cells(match.group(0))
            quoted = [
                (position, len(rows))
                for heading, rows in seed_sections(match.group("folder")).items()
                if heading.startswith(f"{task}, ")
                for position, row in enumerate(rows, 1)
                if row[-3:] == [mean, iqm, paper]  # the last three columns, whatever the number of seeds
            ]
            where = f"{page.relative_to(ROOT)}: {match.group(0)}"
            assert quoted, f"{where} is in no row of results/{match.group('folder')}/seeds.md"
            assert f"{quoted[0][0]} of {quoted[0][1]}" == rank, f"{where}: the rank by mean differs"
            checked += 1
    # the README's summary, the report's and one table per algorithm page: six tasks each
    assert checked >= 6 * 8


def test_the_readme_is_short():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines: move the detail to docs/"


@pytest.mark.skipif(importlib.util.find_spec("sphinx") is None, reason="sphinx is not installed (the docs extra)")
def test_the_docs_build_with_warnings_as_errors(tmp_path):
    command = [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", "-d", str(tmp_path / "doctrees")]
    result = subprocess.run([*command, str(ROOT / "docs"), str(tmp_path / "html")], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    for page in ("index", "modules/softcon", "common/api", "report/index", "report/hopper"):
        assert (tmp_path / "html" / f"{page}.html").is_file()
