"""Final evaluation of each run directory under a folder, and mean ± std per algorithm.

    python examples/summarize_runs.py runs/bail-vs-bc
"""

import csv
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

root = Path(sys.argv[1])
finals = defaultdict(list)
for config in sorted(root.glob("*/config.json")):
    run = config.parent
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    algo = json.loads(config.read_text())["algo"]
    last = rows[-1]
    finals[algo].append(float(last["return_mean"]))
    seconds = list(csv.DictReader(open(run / "timings.csv")))[-1]["wall_time_s"]
    print(f"{run.name:16} {algo:8} update {last['update']:>7}  return {float(last['return_mean']):8.1f} "
          f"± {float(last['return_std']):6.1f}  normalised {float(last['normalized_mean']):5.1f}  "
          f"selected {last['selected']:>7}  {float(seconds):6.0f} s")
for algo, values in finals.items():
    print(f"{algo:8} final return over {len(values)} seeds: {np.mean(values):.1f} ± {np.std(values):.1f}")
