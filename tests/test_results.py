"""The committed results regenerate: `bail report` (and `experiments/compare_selectors.py` where a
study has its verdict) on each docs/results/<name>/ directory, from
exactly the files in the repository, gives its committed tables back byte for byte."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bail.report import report

ROOT = Path(__file__).parent.parent
RESULTS = sorted(p.parent.parent for p in (ROOT / "docs" / "results").glob("*/report/table1.md"))


@pytest.mark.parametrize("results", RESULTS, ids=[p.name for p in RESULTS])
def test_committed_report_regenerates_byte_for_byte(results, tmp_path):
    assert (results / "runs").is_dir(), f"{results}: a report without the run files it was made from"
    report(results, tmp_path / "report")
    for table in ("table1.md", "table1.csv"):
        assert (tmp_path / "report" / table).read_bytes() == (results / "report" / table).read_bytes(), table


VERDICTS = sorted(p.parent for p in (ROOT / "docs" / "results").glob("*/against_bail_paper.md"))


@pytest.mark.parametrize("results", VERDICTS, ids=[p.name for p in VERDICTS])
def test_committed_verdict_regenerates_byte_for_byte(results, tmp_path):
    out = tmp_path / "against_bail_paper.md"
    subprocess.run([sys.executable, ROOT / "experiments" / "compare_selectors.py", results, "--out", out],
                   check=True, capture_output=True)
    assert out.read_bytes() == (results / "against_bail_paper.md").read_bytes()


def test_run_files_under_docs_results_are_not_ignored():
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    paths = [f"docs/results/x/runs/b/{a}/s0/{f}" for a in ("bail", "bcq")
             for f in ("config.json", "metrics.csv", "timings.csv", "envelope.json", "envelope.png")]
    paths += ["docs/results/x/batches/b.json", "docs/results/x/sweep.json", "docs/results/x/report/fig.png"]
    ignored = subprocess.run(["git", "check-ignore", "--no-index", *paths], cwd=ROOT, capture_output=True, text=True)
    assert ignored.stdout == "", f"ignored by .gitignore: {ignored.stdout}"
    assert subprocess.run(["git", "check-ignore", "-q", "--no-index", "runs/x/metrics.csv"], cwd=ROOT).returncode == 0
