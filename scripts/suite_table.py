#!/usr/bin/env python3
"""One table for a suite of `deformstream eval --json` reports (scripts/fast-motion-suite).

    scripts/suite_table.py OUT_DIR NAME [NAME ...]

Reads OUT_DIR/NAME.json (the first mode of each report), prints a Markdown table and writes
it to OUT_DIR/summary.md, with the same figures in OUT_DIR/summary.json. The suite row
averages the recordings' means, medians and shares (each recording weighs the same), sums
frames, lost frames and re-detections, takes the 95th percentile of evaluations over every
frame and the frame rate as frames over the summed registration time.
"""
import json
import math
import sys
from pathlib import Path


def percentile(values, q):
    """Linear-interpolated percentile of a list, q in [0, 1]."""
    v = sorted(values)
    if not v:
        return 0.0
    x = q * (len(v) - 1)
    lo = math.floor(x)
    hi = min(lo + 1, len(v) - 1)
    return v[lo] + (v[hi] - v[lo]) * (x - lo)


def row(name, report):
    m = report["modes"][0]
    g = m["geodesic"] or {}
    frames = m["per_frame"]
    return {
        "name": name,
        "mode": m["mode"],
        "frames": m["frames"],
        "no_person_frames": report.get("no_person_frames", 0),
        "geo_mean_cm": g.get("mean_cm"),
        "geo_median_cm": g.get("median_cm"),
        "under_5cm": g.get("under_5cm"),
        "under_10cm": g.get("under_10cm"),
        "lost": m["lost"],
        "redetections": m["redetections"],
        "evaluations_mean": m["iterations_mean"],
        "evaluations_p95": m["iterations_p95"],
        "register_fps": m["register_fps"],
        "_iterations": [f["iterations"] for f in frames],
        "_register_ms": sum(f["register_ms"] for f in frames),
    }


def markdown_table(rows, suite):
    """The Markdown table of recording rows (dicts as `row` gives, or as summary.json holds
    them) and the suite row, bold; shared with scripts/results.py."""
    lines = [
        "| recording | frames | geo mean cm | geo median cm | < 5 cm | < 10 cm | lost | re-detections | evaluations / frame (mean, p95) | register fps |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in list(rows) + [suite]:
        name = f"**{r['name']}**" if r is suite else r["name"]
        redet = f"{r['redetections']} ({100 * r['redetections'] / max(r['frames'], 1):.0f} %)"
        lines.append(
            f"| {name} | {r['frames']} | {r['geo_mean_cm']:.2f} | {r['geo_median_cm']:.2f} | "
            f"{100 * r['under_5cm']:.1f} % | {100 * r['under_10cm']:.1f} % | {r['lost']} | {redet} | "
            f"{r['evaluations_mean']:.1f}, {r['evaluations_p95']:.0f} | {r['register_fps']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def main():
    out = Path(sys.argv[1])
    rows = [row(n, json.loads((out / f"{n}.json").read_text())) for n in sys.argv[2:]]
    if not rows:
        sys.exit("suite_table.py: no recordings")
    its = [i for r in rows for i in r["_iterations"]]
    ms = sum(r["_register_ms"] for r in rows)
    mean = lambda k: sum(r[k] for r in rows) / len(rows)
    suite = {
        "name": "suite",
        "frames": sum(r["frames"] for r in rows),
        "no_person_frames": sum(r["no_person_frames"] for r in rows),
        "geo_mean_cm": mean("geo_mean_cm"),
        "geo_median_cm": mean("geo_median_cm"),
        "under_5cm": mean("under_5cm"),
        "under_10cm": mean("under_10cm"),
        "lost": sum(r["lost"] for r in rows),
        "redetections": sum(r["redetections"] for r in rows),
        "evaluations_mean": sum(its) / len(its),
        "evaluations_p95": percentile(its, 0.95),
        "register_fps": len(its) / (ms / 1e3) if ms > 0 else 0.0,
    }
    table = markdown_table(rows, suite)
    (out / "summary.md").write_text(table)
    clean = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
    (out / "summary.json").write_text(json.dumps({"recordings": clean, "suite": suite}, indent=1))
    sys.stdout.write(table)


if __name__ == "__main__":
    main()
