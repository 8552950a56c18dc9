"""Every link in the repository's Markdown resolves, and no data file under docs/ is orphaned
(issue 35, point 3): `scripts/check_links.py` on this tree, and on a small tree made to fail."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "scripts" / "check_links.py"


def load_checker():
    spec = importlib.util.spec_from_file_location("check_links", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["check_links"] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


def test_every_link_in_the_repository_resolves_and_no_data_is_orphaned():
    done = subprocess.run([sys.executable, str(SCRIPT)], capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stdout + done.stderr


def write(root: Path, name: str, text: str) -> None:
    path = root / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_the_checker_reports_broken_links_bad_anchors_and_orphans(tmp_path):
    checker = load_checker()
    write(tmp_path, "README.md", "# Top\n\nSee [the page](docs/page.md#results-at-last) and\n"
                                 "[a wrapped\nlink](docs/gone.md).\n\n```sh\n[not a link](nowhere.md)\n```\n"
                                 "`[code](nowhere.md)` and [out](../../etc/passwd) and [web](https://example.org/x)\n")
    write(tmp_path, "docs/page.md", "# Page\n\n## Results, at last\n\n[up](../README.md#top) "
                                    "[bad anchor](#no-such-heading) [run](data/runs/a/) "
                                    "![curve](figures/curve.png)\n")
    write(tmp_path, "docs/data/runs/a/report.md", "[sibling](../b/selected.csv)\n")
    write(tmp_path, "docs/data/runs/a/curves.csv", "x\n")
    write(tmp_path, "docs/data/runs/b/selected.csv", "x\n")  # reached through a's report
    write(tmp_path, "docs/data/runs/b/orphan.csv", "x\n")
    write(tmp_path, "docs/data/bench/lonely/one.csv", "x\n")
    write(tmp_path, "docs/data/bench/lonely/two.csv", "x\n")
    write(tmp_path, "docs/figures/curve.png", "")

    report = checker.check(tmp_path)

    broken = [str(p) for p in sorted(report.broken, key=lambda p: (p.file, p.line))]
    assert broken == [
        "README.md:5: broken link 'docs/gone.md' (no such file or folder)",
        "README.md:10: broken link '../../etc/passwd' (outside the repository)",
        "docs/page.md:5: broken link '#no-such-heading' (no heading #no-such-heading in docs/page.md)",
    ], broken
    # The fully orphaned folder is named once; the orphan beside a reached file by itself.
    assert report.orphans == ["docs/data/bench/", "docs/data/runs/b/orphan.csv"]
    assert not report.ok
    assert checker.main([str(tmp_path)]) == 1


def test_an_index_of_the_topics_reaches_no_run(tmp_path):
    # Links to docs/data/, to a topic folder, or to folders from a page inside docs/data/ (an
    # index) do not make a run reached: each run is linked by the page that cites it.
    checker = load_checker()
    write(tmp_path, "README.md", "[all](docs/data/) [topic](docs/data/x/) [index](docs/data/README.md) "
                                 "[one](docs/data/x/run1/a.csv)\n")
    write(tmp_path, "docs/data/README.md", "[x](x/) [run2](x/run2/)\n")
    write(tmp_path, "docs/data/x/run1/a.csv", "x\n")
    write(tmp_path, "docs/data/x/run2/b.csv", "x\n")
    write(tmp_path, "docs/data/y/run3/c.csv", "x\n")
    report = checker.check(tmp_path)
    assert report.broken == []
    assert report.orphans == ["docs/data/x/run2/", "docs/data/y/"]


def test_a_clean_tree_passes(tmp_path):
    checker = load_checker()
    write(tmp_path, "README.md", "[page](docs/page.md#a-heading-with-code-and-punctuation) "
                                 "[data](docs/data/topic/run/) <img src=\"docs/figures/f.png\">\n")
    write(tmp_path, "docs/page.md", "## A heading with `code`, and punctuation!\n")
    write(tmp_path, "docs/data/topic/run/trials.csv", "x\n")
    write(tmp_path, "docs/figures/f.png", "")
    report = checker.check(tmp_path)
    assert report.ok, (report.broken, report.orphans)
    assert report.links == 3 and report.data_files == 2
    assert checker.main([str(tmp_path)]) == 0
