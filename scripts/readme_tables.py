"""The README's result tables, made from result files committed in the repository.

    python scripts/readme_tables.py           # rewrite the tables in README.md
    python scripts/readme_tables.py --check   # exit 1 if README.md is out of date (a test runs this)

`docs/data/results/NAME/trials.csv` holds one evaluation each (100 paired trials per cell, seed 0,
T = 5000 steps), written by the commands in `RESULTS` below. `huauv report` turns them into the
paper's Table I and the paired ratios to Bug2, and this script puts its output between the
markers `<!-- report:begin -->` and `<!-- report:end -->` in README.md. To refresh the figures,
rerun the commands (each writes its folder; only trials.csv is kept), then this script.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "data" / "results"
README = REPO / "README.md"
BEGIN, END = "<!-- report:begin -->", "<!-- report:end -->"

#: Folder -> the `huauv eval` policy that wrote it. The baseline (Bug2) comes first.
RESULTS_POLICIES = {
    "bug2": "bug2",
    "dsac_guarded": "guarded:distilled",
    "pursuit_guarded": "guarded:pursuit",
    "dsac_bare": "distilled",
    "dsac_bare_policy": "distilled-bare",
    "rl": "rl",
    "oracle": "oracle",
}


def huauv_exe() -> Path:
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    return (target if target.is_absolute() else REPO / target) / "release" / "huauv"


def report() -> str:
    folders = [str(RESULTS / name) for name in RESULTS_POLICIES]
    done = subprocess.run([str(huauv_exe()), "report", *folders], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"huauv report failed: {done.stderr.strip()}")
    # Folder paths stay out of the README: the labels name the policies.
    return done.stdout.strip() + "\n"


def evaluate() -> None:
    """Reruns every evaluation (minutes), keeping each folder's trials.csv."""
    for name, policy in RESULTS_POLICIES.items():
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [str(huauv_exe()), "eval", "--policy", policy, "--trials", "100", "--out", tmp, "--force"]
            print(" ".join(cmd[1:]), file=sys.stderr)
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            (RESULTS / name).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(Path(tmp) / "trials.csv", RESULTS / name / "trials.csv")


def spliced(readme: str, tables: str) -> str:
    if readme.count(BEGIN) != 1 or readme.count(END) != 1:
        raise SystemExit(f"{README}: expected one {BEGIN} and one {END}")
    head, rest = readme.split(BEGIN)
    _, tail = rest.split(END)
    return f"{head}{BEGIN}\n{tables}{END}{tail}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", action="store_true", help="only check that README.md is up to date")
    p.add_argument("--evaluate", action="store_true", help="first rerun the evaluations into docs/data/results")
    args = p.parse_args()
    if args.evaluate:
        evaluate()
    readme = README.read_text()
    new = spliced(readme, report())
    if args.check:
        if new != readme:
            raise SystemExit("README.md's result tables are not what `python scripts/readme_tables.py` makes "
                             "from docs/data/results: run it and commit the result")
        return
    if new != readme:
        tmp = README.with_suffix(".md.tmp")
        tmp.write_text(new)
        tmp.replace(README)
        print(f"{README}: tables rewritten")


if __name__ == "__main__":
    main()
