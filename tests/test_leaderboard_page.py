"""The leaderboard page in a real headless browser (Debian's chromium; `.ci/run` installs it): it loads without a
script error, its first table has the rows of the committed records, and clicking a column heading sorts it
(the page's ``#sort=N`` clicks heading N on load, so Chromium's ``--dump-dom`` shows the sorted table)."""

from __future__ import annotations

import contextlib
import io
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest

from benchmark import cli

REPO = Path(__file__).resolve().parent.parent
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="no chromium (.ci/run installs Debian's)")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-logging=stderr", "--v=0", "--virtual-time-budget=3000"]


class Tables(HTMLParser):
    """Every table of a page: a list of rows, each a list of cell texts (headings first)."""

    def __init__(self):
        super().__init__()
        self.tables, self._cell = [], None

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr" and self.tables:
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self._cell = ""

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[-1][-1].append(self._cell.strip())
            self._cell = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


@pytest.fixture(scope="module")
def page(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("page")
    with contextlib.redirect_stdout(io.StringIO()):
        assert cli.main(["leaderboard", "--records", str(REPO / "leaderboards" / "results"), "--out", str(out)]) == 0
    return out


def dump(page: Path, fragment: str, tmp_path: Path) -> tuple[list, str]:
    proc = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom",
                           (page / "leaderboard.html").as_uri() + fragment], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    parser = Tables()
    parser.feed(proc.stdout)
    return parser.tables, proc.stderr


def number(cell: str) -> float:
    m = re.match(r"\s*([+-]?\d+(?:\.\d+)?)", cell.replace("−", "-"))
    return float(m.group(1)) if m else float("-inf")


def test_the_page_loads_without_a_script_error_and_shows_every_row(page, tmp_path):
    tables, log = dump(page, "", tmp_path)
    assert "Uncaught" not in log and "SyntaxError" not in log
    expected = pd.read_csv(page / "leaderboard.csv")
    first = tables[0]
    assert first[0][:4] == ["method", "kind", "runs", "exact"]
    assert sorted(r[0] for r in first[1:]) == sorted(expected[expected["dataset_id"] == expected["dataset_id"].iloc[0]]
                                                     ["method"].drop_duplicates())


def test_clicking_a_heading_sorts_the_table(page, tmp_path):
    moving = 4  # the column index of "exact_moving": the table comes sorted by exact, not by it
    unsorted, _ = dump(page, "", tmp_path)
    assert unsorted[0][0][moving] == "exact_moving"
    before = [number(r[moving]) for r in unsorted[0][1:]]
    assert before != sorted(before, reverse=True)  # else the check below would pass without a script
    tables, log = dump(page, f"#sort={moving}", tmp_path)
    assert "Uncaught" not in log
    rows = tables[0][1:]
    values = [number(r[moving]) for r in rows]
    assert values == sorted(values, reverse=True)  # the first click sorts highest first
    assert sorted(map(tuple, rows)) == sorted(map(tuple, unsorted[0][1:]))  # the same rows, reordered
    by_runs, _ = dump(page, "#sort=0", tmp_path)  # a text column sorts by its text
    names = [r[0] for r in by_runs[0][1:]]
    assert names == sorted(names, reverse=True)
