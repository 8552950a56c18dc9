"""The README's result tables are made by `scripts/readme_tables.py` from the result files in
docs/data/results (issue 16, point 5): anyone can check them, and they cannot drift from the data."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import huauv_cli

REPO = Path(__file__).resolve().parents[2]


def test_the_readme_tables_are_what_the_committed_results_give():
    huauv_cli()
    done = subprocess.run([sys.executable, str(REPO / "scripts" / "readme_tables.py"), "--check"],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
