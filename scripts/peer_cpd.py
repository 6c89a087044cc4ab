#!/usr/bin/env python3
"""Scores pycpd's non-rigid Coherent Point Drift as a tracker on frames that
`deformstream eval --export-truth DIR` wrote, the way `eval` scores deformstream.

    peer_cpd.py DIR OURS.json [--points 1000] [--json OUT.json]

CPD (Myronenko & Song 2010; pycpd's DeformableRegistration) moves a subsample of the rest
template's vertices onto each frame's scan. It tracks: frame 0 starts from the true template
posed in the camera frame (an oracle start deformstream does not get: it cold-starts), and
every later frame from the previous frame's result. Each scan point then takes the rest
position of its nearest moved vertex; its error is the distance on the rest template to the
rest position it truly shows (eval's Euclidean correspondence error). OURS.json is
`deformstream eval --json` on the same frames: its first mode is the other row.
"""
import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from pycpd import DeformableRegistration

# CPD's parameters, metres: the coherence kernel's width beta, the regularisation alpha, the
# outlier weight w and the starting variance sigma2 (a tracker's: the start is near the
# answer; pycpd's own start, the mean squared distance of all pairs, undoes a good start).
# Chosen for the peer's benefit by a small sweep on frames 0-2 of recordings/arms (mean error
# there: pycpd's defaults and sigma2 from the data 24-25 cm; beta 0.2, alpha 2, sigma2 (5
# cm)^2 7.8-13.2 cm; beta 0.3, alpha 100: 7.5-11.1 cm; alpha 500: 7.0-8.9 cm but barely
# deforms). See docs/experiments/live-latency.md.
BETA_M = 0.3
ALPHA = 100.0
OUTLIER_W = 0.1
SIGMA2_START = 0.05**2
MAX_ITERATIONS = 50
TOLERANCE = 1e-4


def load(path):
    return json.loads(Path(path).read_text())


def nearest(points, sources):
    """Index of the nearest row of `sources` for every row of `points` (chunks: memory)."""
    out = np.empty(len(points), dtype=np.int64)
    for i in range(0, len(points), 512):
        d = ((points[i : i + 512, None, :] - sources[None, :, :]) ** 2).sum(-1)
        out[i : i + 512] = d.argmin(1)
    return out


def error_stats(errors_m):
    e = np.asarray(errors_m) * 100.0
    return {
        "count": int(e.size),
        "mean_cm": float(e.mean()),
        "median_cm": float(np.median(e)),
        "p95_cm": float(np.percentile(e, 95)),
        "under_5cm": float((e < 5.0).mean()),
        "under_10cm": float((e < 10.0).mean()),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir", help="folder written by deformstream eval --export-truth")
    ap.add_argument("ours", help="deformstream eval --json of the same frames")
    ap.add_argument("--points", type=int, default=1000, help="template vertices and scan points CPD uses")
    ap.add_argument("--json", help="write both rows (and the load average) as JSON here")
    args = ap.parse_args()

    root = Path(args.dir)
    template = load(root / "template.json")
    rest = np.asarray(template["vertices"], dtype=np.float64)
    frames = sorted(root.glob("frame_*.json"))
    if not frames:
        sys.exit(f"{root}: no frame_*.json (run deformstream eval --export-truth {root})")
    rng = np.random.default_rng(20261221)
    keep = np.sort(rng.choice(len(rest), size=min(args.points, len(rest)), replace=False))

    moved = None
    errors, ms = [], []
    for i, path in enumerate(frames):
        f = load(path)
        scan = np.asarray(f["scan"], dtype=np.float64)
        if len(scan) == 0:
            print(f"{path.name}: empty scan, skipped", file=sys.stderr)
            continue
        if moved is None:
            moved = np.asarray(f["template_in_camera"], dtype=np.float64)[keep]
        target = scan[np.sort(rng.choice(len(scan), size=min(args.points, len(scan)), replace=False))]
        t = time.perf_counter()
        reg = DeformableRegistration(
            X=target,
            Y=moved,
            alpha=ALPHA,
            beta=BETA_M,
            w=OUTLIER_W,
            sigma2=SIGMA2_START,
            max_iterations=MAX_ITERATIONS,
            tolerance=TOLERANCE,
        )
        moved, _ = reg.register()
        ms.append((time.perf_counter() - t) * 1e3)
        truth = f["truth_rest"]
        scored = np.array([t is not None for t in truth])
        if scored.any():
            true_rest = np.asarray([t for t in truth if t is not None], dtype=np.float64)
            pred_rest = rest[keep][nearest(scan[scored], moved)]
            errors.extend(np.linalg.norm(pred_rest - true_rest, axis=1))
        print(f"\r  pycpd: frame {i + 1}/{len(frames)}, {ms[-1]:.0f} ms", end="", file=sys.stderr)
    print(file=sys.stderr)

    ours = load(args.ours)
    mode = ours["modes"][0]
    rows = [
        {
            "tracker": f"deformstream ({mode['mode']})",
            "frames": mode["frames"],
            "points": f"{ours['mean_scan_points']:.0f} scan points",
            "ms_p50": mode["register_ms"]["p50_ms"],
            "euclidean": mode["euclidean"],
        },
        {
            "tracker": f"pycpd non-rigid CPD (beta {BETA_M} m, alpha {ALPHA}, w {OUTLIER_W})",
            "frames": len(ms),
            "points": f"{len(keep)} template, {args.points} scan points",
            "ms_p50": float(np.median(ms)),
            "euclidean": error_stats(errors),
        },
    ]
    print(f"{ours['recording']}, {len(ms)} frames:")
    print(f"  {'tracker':58} {'frames':>6} {'ms/frame p50':>13} {'mean cm':>8} {'median cm':>9} {'< 5 cm':>7}")
    for r in rows:
        e = r["euclidean"]
        print(
            f"  {r['tracker']:58} {r['frames']:>6} {r['ms_p50']:>13.1f} {e['mean_cm']:>8.2f} "
            f"{e['median_cm']:>9.2f} {100 * e['under_5cm']:>6.1f}%"
        )
    if args.json:
        report = {"recording": ours["recording"], "load_after": os.getloadavg()[0], "rows": rows}
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
