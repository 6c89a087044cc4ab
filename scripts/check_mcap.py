#!/usr/bin/env python3
"""Reads what `deformstream run --record OUT.mcap` wrote with two independent ROS 2 decoders,
Foxglove's `mcap` + `mcap-ros2-support` and `rosbags`, and checks it against the README: the
ros2 profile, every message decoded by both alike, one scan, template and /tf message per
registered frame, one diagnostics message per frame (skipped ones included), and point
clouds whose correspondences are consistent with the template they name. With --rerun BIN it
also has the rerun viewer's own MCAP loader (`rerun mcap convert`) turn the clouds into
Points3D and /tf into Transform3D, one per registered frame.

    check_mcap.py FILE.mcap [--frames N] [--registered N] [--skipped N] [--rerun BIN]
                  [--screenshot OUT.png] [--people N]

--people N: a recording of `run --people`: the clouds carry a `person` field, each person's
scan points are checked against that person's template, /tf holds one transform per
registered person (`deformstream/template/<id>`), the diagnostics a status of the frame and
one per person, and N distinct ids must appear.

--screenshot opens the file in the real viewer (headless, as check_rrd.py does for .rrd) and
checks that the 3D view shows the point clouds.

Prints one line per check and exits non-zero on the first failure.
"""
import argparse
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

SCAN, TEMPLATE, TF, DIAG = ("/deformstream/scan", "/deformstream/template", "/tf",
                            "/deformstream/diagnostics")
MESH = "/deformstream/template_mesh"
TYPES = {SCAN: "sensor_msgs/msg/PointCloud2", TEMPLATE: "sensor_msgs/msg/PointCloud2",
         TF: "tf2_msgs/msg/TFMessage", DIAG: "diagnostic_msgs/msg/DiagnosticArray",
         MESH: "visualization_msgs/msg/Marker"}
NUMPY = {7: "<f4", 6: "<u4"}


def fail(message):
    print(f"FAIL {message}")
    sys.exit(1)


def cloud(msg):
    """A PointCloud2 as a numpy structured array."""
    dtype = np.dtype({"names": [f.name for f in msg.fields],
                      "formats": [NUMPY[f.datatype] for f in msg.fields],
                      "offsets": [f.offset for f in msg.fields], "itemsize": msg.point_step})
    return np.frombuffer(bytes(msg.data), dtype=dtype, count=msg.width * msg.height)


def check_with_rerun(rerun_bin, path, registered):
    """rerun's MCAP loader: a Points3D per cloud message and a Transform3D per /tf message."""
    import rerun as rr

    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "converted.rrd"
        done = subprocess.run([rerun_bin, "mcap", "convert", str(path), "-o", str(rrd)],
                              capture_output=True, text=True)
        if done.returncode != 0:
            fail(f"rerun mcap convert: {done.stderr[-2000:]}")
        rows = Counter()
        for c in rr.experimental.RrdReader(str(rrd)).stream().to_chunks():
            names = {f.name for f in c.to_record_batch().schema}
            for column in ("Points3D:positions", "Transform3D:quaternion"):
                if column in names:
                    rows[(c.entity_path, column)] += c.num_rows
    want = {(SCAN, "Points3D:positions"), (TEMPLATE, "Points3D:positions"),
            (TF, "Transform3D:quaternion")}
    for key in want:
        if rows[key] != registered:
            fail(f"rerun's MCAP loader: {rows[key]} rows of {key[1]} at {key[0]}, expected {registered}")
    print(f"rerun: the clouds load as Points3D and /tf as Transform3D, {registered} each")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("file", type=Path)
    ap.add_argument("--frames", type=int, help="frames out of the pipeline")
    ap.add_argument("--registered", type=int, help="frames with a registration")
    ap.add_argument("--skipped", type=int, default=0, help="skipped frames")
    ap.add_argument("--rerun", help="the rerun binary: also load the file with rerun's MCAP loader")
    ap.add_argument("--screenshot", type=Path, help="with --rerun: render it in the viewer into this PNG")
    ap.add_argument("--people", type=int, help="several people: the ids expected")
    ap.add_argument("--max-median-mm", type=float, default=10.0,
                    help="largest median scan->template distance of a registered scan")
    a = ap.parse_args()

    with open(a.file, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        if reader.get_header().profile != "ros2":
            fail(f"profile {reader.get_header().profile!r}, expected 'ros2'")
        foxglove = [(c.topic, s.name, m.log_time, d)
                    for s, c, m, d in reader.iter_decoded_messages()]
    print(f"mcap-ros2-support: {len(foxglove)} messages decoded")
    with AnyReader([a.file]) as reader:
        bags = [(c.topic, c.msgtype, t, reader.deserialize(raw, c.msgtype))
                for c, t, raw in reader.messages()]
    print(f"rosbags: {len(bags)} messages decoded")
    if len(bags) != len(foxglove):
        fail(f"the decoders disagree: {len(foxglove)} against {len(bags)} messages")
    counts = Counter(t for t, *_ in foxglove)
    for topic, ty in TYPES.items():
        names = {n for t, n, *_ in foxglove if t == topic}
        if names - {ty}:
            fail(f"{topic}: types {names}, expected {ty}")
    print("topics:", dict(counts))

    diags = [d for t, _, _, d in foxglove if t == DIAG]
    levels = Counter(d.status[0].level for d in diags)
    skips = [d.status[0] for d in diags if d.status[0].message.startswith("frame skipped")]
    for st in skips:
        print(f"skipped: {dict((v.key, v.value) for v in st.values)['frame']} ({st.message})")
    errors = len(skips)
    if errors != a.skipped:
        fail(f"{errors} skipped-frame diagnostics, expected {a.skipped}")
    if a.frames is not None and len(diags) != a.frames + a.skipped:
        fail(f"{len(diags)} diagnostics for {a.frames} frames and {a.skipped} skipped")
    for topic in (SCAN, TEMPLATE, TF):
        if a.registered is not None and counts[topic] != a.registered:
            fail(f"{topic}: {counts[topic]} messages for {a.registered} registered frames")

    scans = [(t, d) for topic, _, t, d in foxglove if topic == SCAN]
    templates = {t: d for topic, _, t, d in foxglove if topic == TEMPLATE}
    ids = set()
    people_at = {}
    for t, scan in scans:
        s, tpl = cloud(scan), cloud(templates[t])
        if a.people is None:
            parts = [(None, s, tpl)]
        else:
            if "person" not in s.dtype.names or "person" not in tpl.dtype.names:
                fail(f"scan at {t}: no person field")
            people = sorted(set(np.unique(tpl["person"]).tolist()))
            if set(np.unique(s["person"]).tolist()) - set(people):
                fail(f"scan at {t}: points of a person without a template")
            parts = [(p, s[s["person"] == p], tpl[tpl["person"] == p]) for p in people]
            people_at[t] = people
            ids.update(people)
        centres = []
        for person, s, tpl in parts:
            who = f"scan at {t}" + ("" if person is None else f", person {person}")
            verts = np.stack([tpl["x"], tpl["y"], tpl["z"]], axis=1)
            pts = np.stack([s["x"], s["y"], s["z"]], axis=1)
            centres.append(verts.mean(axis=0))
            if len(pts) == 0:
                continue
            if s["vertex"].max() >= len(verts):
                fail(f"{who}: a vertex index past the template")
            to_vertex = np.linalg.norm(pts - verts[s["vertex"]], axis=1)
            # The stated distance is to the surface near that vertex: never more than to it.
            if (s["distance"] - to_vertex).max() > 1e-4:
                fail(f"{who}: a distance longer than the way to its own vertex")
            median_mm = float(np.median(s["distance"])) * 1e3
            if median_mm > a.max_median_mm:
                fail(f"{who}: median distance {median_mm:.1f} mm")
            # A person partly hidden shows a part of the body: its centroid is not the
            # template's, but its points still lie at the vertices they name.
            if np.median(to_vertex) > 0.05 or (
                    person is None and np.linalg.norm(pts.mean(axis=0) - verts.mean(axis=0)) > 0.3):
                fail(f"{who}: the template is not where the scan is")
            if len(np.unique(s["rgb"].view("<u4"))) < 100:
                fail(f"{who}: fewer than 100 correspondence colours")
        for i in range(len(centres)):
            for j in range(i):
                if np.linalg.norm(centres[i] - centres[j]) < 0.2:
                    fail(f"scan at {t}: two people's templates in one place")
    if a.people is not None:
        if len(ids) != a.people:
            fail(f"{len(ids)} ids {sorted(ids)} in the clouds, expected {a.people}")
        print(f"people: ids {sorted(ids)}, each scan against its own template")
    meshes = [(t, d) for topic, _, t, d in foxglove if topic == MESH]
    if meshes:
        expected = (a.registered if a.people is None
                    else sum(len(p) for p in people_at.values()))
        if expected is not None and len(meshes) != expected:
            fail(f"{MESH}: {len(meshes)} messages, expected {expected}")
        for t, m in meshes:
            tpl = cloud(templates[t])
            if a.people is not None:
                if m.id not in people_at[t]:
                    fail(f"{MESH} at {t}: marker id {m.id} is no person of that frame")
                tpl = tpl[tpl["person"] == m.id]
            verts = np.stack([tpl["x"], tpl["y"], tpl["z"]], axis=1).astype(np.float64)
            corners = np.array([[p.x, p.y, p.z] for p in m.points])
            if m.type != 11 or len(corners) % 3 or len(m.colors) != len(corners):
                fail(f"{MESH}: not a coloured TRIANGLE_LIST ({m.type}, {len(corners)} points)")
            # Every corner is one of the template's vertices at that instant.
            sample = corners[:: max(1, len(corners) // 500)]
            d = np.min(np.linalg.norm(sample[:, None, :] - verts[None, :, :], axis=2), axis=1)
            if d.max() > 1e-5:
                fail(f"{MESH} at {t}: a corner {d.max() * 1e3:.3f} mm from every template vertex")
        print(f"mesh: {len(meshes)} TRIANGLE_LIST markers of {len(meshes[0][1].points) // 3} triangles")
    for t, tf in ((t, d) for topic, _, t, d in foxglove if topic == TF):
        children = (["deformstream/template"] if a.people is None
                    else [f"deformstream/template/{p}" for p in people_at.get(t, [])])
        if sorted(tr.child_frame_id for tr in tf.transforms) != sorted(children):
            fail(f"/tf at {t}: {[tr.child_frame_id for tr in tf.transforms]}, expected {children}")
        for tr in tf.transforms:
            q = tr.transform.rotation
            if tr.header.frame_id != "camera":
                fail(f"/tf: {tr.header.frame_id} -> {tr.child_frame_id}")
            if abs(np.linalg.norm([q.x, q.y, q.z, q.w]) - 1) > 1e-4:
                fail("/tf: a rotation that is not a unit quaternion")
    if a.people is not None:
        for d in diags:
            first, rest = d.status[0], d.status[1:]
            if first.name != "deformstream: people":
                fail(f"diagnostics: the first status is {first.name!r}, not the frame's")
            values = dict((v.key, v.value) for v in first.values)
            if "frame skipped" in first.message:
                continue
            named = [int(x) for x in values["people"].split()]
            if [st.name for st in rest] != [f"deformstream: person {p}" for p in named]:
                fail(f"diagnostics: statuses {[st.name for st in rest]} for people {named}")
    # Both decoders give the same values.
    for (t1, _, _, d1), (t2, _, _, d2) in zip(sorted(foxglove, key=lambda m: (m[2], m[0])),
                                             sorted(bags, key=lambda m: (m[2], m[0]))):
        if t1 != t2:
            fail(f"message order differs: {t1} against {t2}")
        if t1 in (SCAN, TEMPLATE) and bytes(d1.data) != bytes(d2.data):
            fail(f"{t1}: the decoders disagree on the point data")
        if t1 == DIAG and [[(v.key, v.value) for v in st.values] for st in d1.status] != \
                [[(v.key, v.value) for v in st.values] for st in d2.status]:
            fail(f"{t1}: the decoders disagree on the values")
    if a.rerun:
        check_with_rerun(a.rerun, a.file, len(scans))
        if a.screenshot:
            sys.path.insert(0, str(Path(__file__).parent))
            import check_rrd

            check_rrd.screenshot(a.file, a.screenshot, a.rerun)
            check_rrd.check_screenshot(a.screenshot, 0.005)
    print(f"mcap ok: {len(scans)} registered frames, {len(diags)} diagnostics "
          f"(levels {dict(levels)}), both decoders agree")


if __name__ == "__main__":
    main()
