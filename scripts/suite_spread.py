#!/usr/bin/env python3
"""The spread of suite results over sensor-noise seeds (scripts/fast-motion-suite with
SEED_OFFSET), one JSON for docs/results.md.

    scripts/suite_spread.py OUT.json SUITE CONFIG=DIR[,DIR...] [CONFIG=DIR[,DIR...] ...]

Each DIR is a suite output folder with its summary.json (scripts/suite_table.py), one per
seed offset, in the same order for every CONFIG. OUT.json holds, per configuration, the suite
row of every run and the worst and best recording of each.
"""
import json
import sys
from pathlib import Path


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    out, suite = Path(sys.argv[1]), sys.argv[2]
    configs = []
    for arg in sys.argv[3:]:
        name, _, dirs = arg.partition("=")
        runs = []
        for d in dirs.split(","):
            s = json.loads((Path(d) / "summary.json").read_text())
            worst = max(s["recordings"], key=lambda r: r["geo_mean_cm"])
            runs.append({
                "geo_mean_cm": s["suite"]["geo_mean_cm"],
                "under_5cm": s["suite"]["under_5cm"],
                "redetection_share": s["suite"]["redetections"] / max(s["suite"]["frames"], 1),
                "evaluations_p95": s["suite"]["evaluations_p95"],
                "lost": s["suite"]["lost"],
                "worst": {"name": worst["name"], "geo_mean_cm": worst["geo_mean_cm"]},
            })
        configs.append({"config": name, "runs": runs})
    n = {len(c["runs"]) for c in configs}
    if len(n) != 1:
        sys.exit("suite_spread.py: every CONFIG needs the same number of runs")
    out.write_text(json.dumps({"suite": suite, "configs": configs}, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
