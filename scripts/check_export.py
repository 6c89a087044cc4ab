#!/usr/bin/env python3
"""Reads what `deformstream run --export DIR` wrote with numpy alone and checks that it is
what the README promises: one frames.jsonl line per frame, per registered frame a binary PLY
of the deformed template (vertex colours, triangles) and an .npy scan->template map whose
surface points, rebuilt from the PLY's triangles and the barycentric coordinates, lie the
stated distance from their scan points.

    check_export.py DIR [--frames N] [--max-median-mm MM] [--people N]

With --people N (an export of `run --people`) every line holds a `people` list instead of one
registration: each person's files are checked the same way, N distinct ids must appear, and
two people registered in one frame must have their templates apart.

Prints one line per check and exits non-zero on the first failure.
"""
import argparse
import json
import sys
from pathlib import Path

import numpy as np

PLY_TYPES = {"float": "<f4", "uchar": "u1", "int": "<i4", "uint": "<u4"}


def read_ply(path):
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    if header[1] != "format binary_little_endian 1.0":
        raise SystemExit(f"{path}: not a binary little-endian PLY: {header[1]}")
    elements, current = [], None
    for line in header:
        words = line.split()
        if words[0] == "element":
            current = (words[1], int(words[2]), [])
            elements.append(current)
        elif words[0] == "property":
            current[2].append(words[1:])
    (vname, nv, vprops), (fname, nf, fprops) = elements
    assert vname == "vertex" and fname == "face", elements
    dtype = np.dtype([(p[-1], PLY_TYPES[p[0]]) for p in vprops])
    verts = np.frombuffer(raw, dtype=dtype, count=nv, offset=end)
    # Every face is a list of 3: a uchar count then three int32 indices.
    faces = np.frombuffer(raw, dtype=np.dtype([("n", "u1"), ("i", "<i4", (3,))]), count=nf,
                          offset=end + nv * dtype.itemsize)
    if not (faces["n"] == 3).all():
        raise SystemExit(f"{path}: a face that is not a triangle")
    xyz = np.stack([verts["x"], verts["y"], verts["z"]], axis=1)
    rgb = np.stack([verts["red"], verts["green"], verts["blue"]], axis=1)
    return xyz, rgb, faces["i"]


def fail(message):
    print(f"FAIL {message}")
    sys.exit(1)


def check_registration(a, line, label):
    """One registration's files; the centre of its template, or None without files."""
    files = line.get("files")
    if not files:
        return None
    xyz, rgb, tris = read_ply(a.dir / files["template"])
    if len(np.unique(rgb, axis=0)) < 100:
        fail(f"{files['template']}: {len(np.unique(rgb, axis=0))} distinct colours")
    m = np.load(a.dir / files["scan_map"])
    names = m.dtype.names
    if names != ("xyz", "vertex", "triangle", "bary", "distance_m"):
        fail(f"{files['scan_map']}: fields {names}")
    if len(m) != line["scan_points"]:
        fail(f"{files['scan_map']}: {len(m)} records for {line['scan_points']} scan points")
    if m["vertex"].max() >= len(xyz) or m["triangle"].max() >= len(tris):
        fail(f"{files['scan_map']}: an index past the template")
    bary = m["bary"]
    if np.abs(bary.sum(axis=1) - 1).max() > 1e-3 or bary.min() < -1e-4:
        fail(f"{files['scan_map']}: barycentric coordinates off the triangle")
    surface = np.einsum("nk,nkd->nd", bary, xyz[tris[m["triangle"]]])
    gap = np.abs(np.linalg.norm(m["xyz"] - surface, axis=1) - m["distance_m"])
    if gap.max() > 1e-3:
        fail(f"{files['scan_map']}: a stated distance {gap.max() * 1e3:.2f} mm off the PLY's surface")
    median_mm = float(np.median(m["distance_m"])) * 1e3
    if median_mm > a.max_median_mm:
        fail(f"{files['scan_map']}: median scan->template distance {median_mm:.1f} mm")
    q = np.array(line["pose"]["rotation_xyzw"])
    if abs(np.linalg.norm(q) - 1) > 1e-3 or len(line["latent"]) == 0:
        fail(f"{label}: pose or latent code malformed")
    return xyz.mean(axis=0)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir", type=Path)
    ap.add_argument("--frames", type=int, help="lines frames.jsonl must hold")
    ap.add_argument("--max-median-mm", type=float, default=10.0,
                    help="largest median scan->surface distance of a registered frame")
    ap.add_argument("--people", type=int, help="an export of several people: the ids expected")
    a = ap.parse_args()
    lines = [json.loads(l) for l in (a.dir / "frames.jsonl").read_text().splitlines()]
    if a.frames is not None and len(lines) != a.frames:
        fail(f"frames.jsonl holds {len(lines)} lines, expected {a.frames}")
    print(f"frames.jsonl: {len(lines)} lines")
    registered, ids = 0, set()
    for line in lines:
        if "skipped" in line:
            print(f"frame {line['index']} ({line['name']}): skipped: {line['skipped']}")
            continue
        if a.people is None:
            registered += check_registration(a, line, f"frame {line['seq']}") is not None
            continue
        if "people" not in line or "files" in line:
            fail(f"frame {line['seq']}: no people list, or a registration of its own")
        centres = []
        for person in line["people"]:
            ids.add(person["id"])
            label = f"frame {line['seq']} person {person['id']}"
            centre = check_registration(a, person, label)
            if centre is not None:
                centres.append(centre)
        for i in range(len(centres)):
            for j in range(i):
                if np.linalg.norm(centres[i] - centres[j]) < 0.2:
                    fail(f"frame {line['seq']}: two people's templates in one place")
        registered += bool(centres)
    if a.people is not None:
        if len(ids) != a.people:
            fail(f"{len(ids)} ids {sorted(ids)}, expected {a.people}")
        print(f"people: ids {sorted(ids)}")
    print(f"export ok: {registered} registered frames, maps consistent with their templates")


if __name__ == "__main__":
    main()
