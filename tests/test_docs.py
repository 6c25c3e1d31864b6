"""The docs: every code block marked runnable runs, every relative link points at a file, and
the README stays a front page."""

import os
import pathlib
import re
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
FENCE = re.compile(r"^```(?P<info>[^\n]*)\n(?P<body>.*?)^```", re.S | re.M)


def _blocks(kind: str):
    for page in PAGES:
        for m in FENCE.finditer(page.read_text()):
            if m.group("info").strip() == f"{kind} runnable":
                line = page.read_text()[: m.start()].count("\n") + 1
                yield pytest.param(m.group("body"), id=f"{page.relative_to(ROOT)}:{line}")


def test_the_docs_have_runnable_blocks_to_run():
    assert len(list(_blocks("python"))) >= 4 and len(list(_blocks("sh"))) >= 1


@pytest.mark.parametrize("code", list(_blocks("python")))
def test_a_runnable_python_block_runs(code, tmp_path):
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env={**os.environ, "MPLBACKEND": "Agg"})
    assert r.returncode == 0, r.stderr[-3000:]


@pytest.mark.parametrize("code", list(_blocks("sh")))
def test_a_runnable_shell_block_runs(code):
    path = os.pathsep.join([str(pathlib.Path(sys.executable).parent), os.environ.get("PATH", "")])
    r = subprocess.run(["bash", "-euo", "pipefail", "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=300, env={**os.environ, "PATH": path})
    assert r.returncode == 0, r.stderr[-3000:]


def test_every_relative_link_in_the_docs_points_at_a_file():
    missing = []
    for page in PAGES:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text()):
            if "://" in target or target.startswith("mailto:"):
                continue
            if not (page.parent / target).exists():
                missing.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not missing, missing


def test_the_readme_is_a_front_page_with_the_two_quick_start_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text) <= 10_500
    assert "make tables" in text and "make test" in text and "docs/configuration.md" in text


def test_the_reference_pages_carry_no_dates_or_commit_hashes():
    """README and docs/*.md say what the code does now: a date or a commit hash belongs to a dated
    results page (docs/results/), which they reach through the results index's anchor for it."""
    date = re.compile(r"\b20\d\d-\d\d-\d\d\b")
    commit = re.compile(r"\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*[0-9])[0-9a-f]{7,40}\b")
    found = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for n, line in enumerate(page.read_text().splitlines(), 1):
            text = re.sub(r"config-[0-9a-f]{16}", "", line)  # a results folder's file name pattern, not a commit
            if date.search(text) or commit.search(text):
                found.append(f"{page.relative_to(ROOT)}:{n}: {line.strip()[:100]}")
    assert not found, "\n".join(found)


def test_every_link_into_the_results_index_names_an_anchor_it_has():
    index = ROOT / "docs" / "results" / "index.md"
    anchors = set(re.findall(r'<a id="([\w-]+)"></a>', index.read_text()))
    pages = {p.stem.split("-", 3)[3] for p in index.parent.glob("20*.md")}
    assert anchors == pages  # one per dated page, named by the page without its date
    reference = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    missing = [f"{page.relative_to(ROOT)} -> #{a}" for page in reference
               for a in re.findall(r"results/index\.md#([\w-]+)", page.read_text()) if a not in anchors]
    assert not missing, missing
