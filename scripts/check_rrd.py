#!/usr/bin/env python3
"""Real-client check of a deformstream .rrd file.

1. Reads the file back with the rerun Python SDK (the same reader any user's notebook would
   use) and checks the entity layout of docs/design.md §7: static view coordinates and pinhole, and one
   row per frame for the scan, depth image and metrics on the `frame` timeline.
2. Checks that the default blueprint's 3D view opens from the sensor (its EyeControls3D).
3. Renders it with the real viewer (headless, software Vulkan under Xvfb) and checks that the
   screenshot shows the scan: enough strongly coloured pixels in the 3D view, not a blank or
   welcome screen.

Exit code 0 when every check passes; the failing check is printed otherwise.
"""
import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def fail(msg):
    print(f"check_rrd: FAIL: {msg}")
    sys.exit(1)


REGISTRATION_ENTITIES = [
    "/world/template",
    "/world/nodes",
    "/world/correspondences",
    "/metrics/energy/total",
    "/metrics/residual_mm/median",
    "/metrics/iterations",
    "/metrics/tracking_state",
    "/metrics/latency_ms/register",
]


def check_registration(path, frames):
    """The registration part of docs/design.md §7: the template's triangles and colours logged once
    (static), its vertex positions once per frame, nodes and correspondence lines per frame."""
    import rerun as rr

    reader = rr.experimental.RrdReader(str(path))
    static_template = False
    for c in reader.stream().to_chunks():
        if c.is_static and c.entity_path == "/world/template":
            static_template = True
    if not static_template:
        fail(f"{path}: the template's triangles and colours are not logged as static data at /world/template")
    store = reader.stream().collect()
    df = store.reader(index="frame", contents="/world/template").to_pandas()
    col = "/world/template:Mesh3D:vertex_positions"
    if col not in df.columns:
        fail(f"{path}: no {col} column (columns: {list(df.columns)})")
    sizes = [len(v) for v in df[col] if v is not None]
    if len(sizes) != frames or min(sizes) < 1000:
        fail(f"{path}: expected {frames} template vertex updates of >= 1000 vertices, got {sizes}")
    tri = "/world/template:Mesh3D:triangle_indices"
    if tri in df.columns:
        n_tri = [len(v) for v in df[tri] if v is not None]
        if not n_tri or min(n_tri) < 1000:
            fail(f"{path}: template triangles missing or too few: {n_tri[:3]}")
    nodes = store.reader(index="frame", contents="/world/nodes").to_pandas()
    ncol = "/world/nodes:Points3D:positions"
    nsizes = [len(v) for v in nodes[ncol] if v is not None] if ncol in nodes.columns else []
    if len(nsizes) != frames or min(nsizes) < 10:
        fail(f"{path}: expected {frames} node sets, got sizes {nsizes}")
    print(f"check_rrd: registration ok: template {sizes[0]} vertices per frame (triangles and colours static), "
          f"{nsizes[0]} nodes per frame")


def entity_rows(reader):
    """The entities with static data, and each entity's row count on the 'frame' timeline."""
    static, rows = set(), {}
    for c in reader.stream().to_chunks():
        if c.is_static:
            static.add(c.entity_path)
        elif "frame" in c.timeline_names:
            rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    return static, rows


def check_layout(path, frames, require):
    import rerun as rr

    reader = rr.experimental.RrdReader(str(path))
    static, rows = entity_rows(reader)
    for e in ("/world", "/world/camera"):
        if e not in static:
            fail(f"{path}: expected static data at {e}, found static {sorted(static)}")
    for e in require:
        n = rows.get(e, 0)
        if n != frames:
            fail(f"{path}: expected {frames} rows at {e} on timeline 'frame', got {n} (all: {rows})")
    df = reader.stream().collect().reader(index="frame", contents="/world/scan").to_pandas()
    col = "/world/scan:Points3D:positions"
    if col not in df.columns:
        fail(f"{path}: no {col} column (columns: {list(df.columns)})")
    sizes = [len(v) for v in df[col] if v is not None]
    if len(sizes) != frames or min(sizes) < 100:
        fail(f"{path}: expected {frames} scans of >= 100 points, got sizes {sizes}")
    print(f"check_rrd: layout ok: {len(rows)} entities on 'frame', scan points per frame {min(sizes)}..{max(sizes)}")


def check_people(path, frames, people):
    """Several people (docs/design.md §8b): one subtree per track id under /world/people/<id>,
    its template's triangles static, its vertex positions on most frames, a labelled box, and a
    "new track" log line per id."""
    import rerun as rr

    reader = rr.experimental.RrdReader(str(path))
    static, rows = entity_rows(reader)
    ids = sorted({e.split("/")[3] for e in rows if e.startswith("/world/people/") and len(e.split("/")) > 4})
    if len(ids) != people:
        fail(f"{path}: expected {people} people under /world/people, found ids {ids}")
    store = reader.stream().collect()
    for i in ids:
        base = f"/world/people/{i}"
        if f"{base}/template" not in static:
            fail(f"{path}: {base}/template has no static triangles")
        n = rows.get(f"{base}/template", 0)
        if n < frames * 0.6:
            fail(f"{path}: {base}/template updated on {n} of {frames} frames")
        df = store.reader(index="frame", contents=f"{base}/box").to_pandas()
        col = f"{base}/box:Boxes3D:labels"
        labels = {str(v[0]) for v in df[col] if v is not None} if col in df.columns else set()
        if labels != {f"person {i}"}:
            fail(f"{path}: {base}/box labels {labels}, expected 'person {i}'")
    # Straight from the chunks: several lines at one time are several rows.
    lines = []
    for c in reader.stream().to_chunks():
        if c.entity_path == "/log" and not c.is_static:
            b = c.to_record_batch()
            if "TextLog:text" in b.schema.names:
                lines += [str(v[0]) for v in b.column("TextLog:text").to_pylist() if v]
    new = sorted(l for l in lines if l.endswith("new track"))
    if new != sorted(f"person {i}: new track" for i in ids):
        fail(f"{path}: new-track log lines {new} for ids {ids}")
    print(f"check_rrd: people ok: ids {', '.join(ids)}, each with its template, box and log line")


def free_display():
    for n in range(90, 140):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            return n
    fail("no free X display number")


def screenshot(path, out, rerun_bin):
    n = free_display()
    xvfb = subprocess.Popen(["Xvfb", f":{n}", "-screen", "0", "1280x720x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for _ in range(50):
            if Path(f"/tmp/.X11-unix/X{n}").exists():
                break
            time.sleep(0.1)
        env = dict(os.environ, DISPLAY=f":{n}")
        env.pop("WAYLAND_DISPLAY", None)
        # The viewer writes the PNG and exits with code 102 by design: judge the file, not the code.
        with tempfile.TemporaryFile() as log:
            try:
                subprocess.run([rerun_bin, str(path), "--screenshot-to", str(out), "--window-size", "1280x720"],
                               env=env, stdout=log, stderr=log, timeout=120)
            except subprocess.TimeoutExpired:
                fail("the viewer did not write a screenshot within 120 s")
            if not Path(out).is_file():
                log.seek(0)
                fail(f"the viewer wrote no screenshot; its output:\n{log.read().decode(errors='replace')[-3000:]}")
    finally:
        xvfb.terminate()
        xvfb.wait()


def check_screenshot(out, min_fraction):
    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(out).convert("RGB")).astype(np.float32) / 255.0
    h, w, _ = img.shape
    # With deformstream's default blueprint the 3D scene is the left three quarters of the
    # viewport (left of it: sources/blueprint panel; right: the image/plot column and the
    # selection panel; below: the timeline).
    view = img[int(0.08 * h):int(0.62 * h), int(0.17 * w):int(0.58 * w)]
    mx, mn = view.max(axis=2), view.min(axis=2)
    sat = (mx - mn) / np.maximum(mx, 1e-6)
    coloured = (sat > 0.45) & (mx > 0.35)
    frac = float(coloured.mean())
    if view.std() < 0.02:
        fail(f"{out}: the 3D view is blank (std {view.std():.4f})")
    if frac < min_fraction:
        fail(f"{out}: only {frac:.4%} of the 3D view is scan-coloured, expected >= {min_fraction:.2%}")
    print(f"check_rrd: screenshot ok: {out} ({w}x{h}), {frac:.2%} of the 3D view shows coloured points")


def check_eye(path):
    """The default blueprint's 3D view opens from the sensor: the file's blueprint store has, under
    the one view of class 3D, an EyeControls3D behind the camera (z < 0 in the RDF world frame),
    looking forward (+z) with the image's up (-y) up."""
    import rerun as rr

    reader = rr.experimental.RrdReader(str(path))
    blueprints = reader.blueprints()
    if not blueprints:
        fail(f"{path}: no blueprint store")
    columns = {}
    for store in blueprints:
        for c in reader.stream(store=store).to_chunks():
            rb = c.to_record_batch()
            entry = columns.setdefault(str(c.entity_path), {})
            for name in rb.schema.names:
                entry.setdefault(name, []).extend(v for v in rb.column(name).to_pylist() if v is not None)
    views = [e for e, cols in columns.items()
             if any("3D" in v for v in cols.get("ViewBlueprint:class_identifier", []))]
    if len(views) != 1:
        fail(f"{path}: expected one 3D view in the blueprint, found {views}")
    eye = columns.get(f"{views[0]}/EyeControls3D")
    if eye is None:
        fail(f"{path}: the 3D view {views[0]} has no EyeControls3D (the viewer would pick its own eye)")

    def vec(name):
        values = eye.get(f"EyeControls3D:{name}")
        if not values or not values[-1]:
            fail(f"{path}: EyeControls3D has no {name}")
        return values[-1][0]

    pos, target, up = vec("position"), vec("look_target"), vec("eye_up")
    if not (pos[2] < 0.0 < target[2] and up[1] < 0.0):
        fail(f"{path}: the eye is not behind the sensor looking forward: position {pos}, target {target}, up {up}")
    print(f"check_rrd: eye ok: the 3D view opens at {pos} looking at {target}")


def check_height(path, height):
    """The subject's height (`--subject-height estimate`): a `metrics/subject_height_m` scalar
    whose last value is within 3 cm of `height`, and a log line when it settled."""
    import rerun as rr

    store = rr.experimental.RrdReader(str(path)).stream().collect()
    m = store.reader(index="frame", contents="/metrics/subject_height_m").to_pandas()
    col = "/metrics/subject_height_m:Scalars:scalars"
    values = [float(v[0]) for v in m[col] if v is not None] if col in m.columns else []
    if not values:
        fail(f"{path}: no {col} values")
    if abs(values[-1] - height) > 0.03:
        fail(f"{path}: the last subject height is {values[-1]:.3f} m, expected {height} ± 0.03")
    log = store.reader(index="frame", contents="/log").to_pandas()
    text = [str(v[0]) for c in log.columns if c.endswith("TextLog:text") for v in log[c] if v is not None]
    settled = [t for t in text if t.startswith("subject height settled at")]
    if not settled:
        fail(f"{path}: no log line says the subject height settled (log: {text[:5]})")
    print(f"check_rrd: height ok: {values[-1]:.3f} m over {len(values)} frames; log: {settled[0]}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("rrd", type=Path)
    ap.add_argument("--frames", type=int, required=True, help="frames the replay logged")
    ap.add_argument("--require", nargs="*", default=["/world/scan", "/world/camera/depth", "/metrics/fps"],
                    help="entities that must have one row per frame")
    ap.add_argument("--registration", action="store_true",
                    help="also require the registration entities (template, nodes, correspondences, metrics)")
    ap.add_argument("--people", type=int, help="several people: this many track ids, each in its subtree")
    ap.add_argument("--height", type=float, help="the subject's true height, metres: the estimate must be logged near it")
    ap.add_argument("--screenshot", type=Path, help="render with the real viewer into this PNG")
    ap.add_argument("--min-coloured", type=float, default=0.005,
                    help="minimum fraction of the 3D view covered by coloured points")
    args = ap.parse_args()
    if not args.rrd.is_file():
        fail(f"{args.rrd}: no such file")
    require = list(args.require)
    if args.registration:
        require += [e for e in REGISTRATION_ENTITIES if e not in require]
    if args.people:
        check_people(args.rrd, args.frames, args.people)
    else:
        check_layout(args.rrd, args.frames, require)
    if args.registration:
        check_registration(args.rrd, args.frames)
    check_eye(args.rrd)
    if args.height is not None:
        check_height(args.rrd, args.height)
    if args.screenshot:
        rerun_bin = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
        screenshot(args.rrd, args.screenshot, rerun_bin)
        check_screenshot(args.screenshot, args.min_coloured)


if __name__ == "__main__":
    main()
