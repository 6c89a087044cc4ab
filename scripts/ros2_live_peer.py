#!/usr/bin/env python3
"""Stands in for a ROS 2 system on rmw_zenoh, to check `deformstream run ros2://` against
implementations independent of deformstream: Eclipse's Python zenoh (the session, the
liveliness graph, zenoh's own attachment serialisation) and rosbags (the bag's raw CDR, the
RIHS01 type hashes that name each topic, the CDR decoder for the results).

It listens on a zenoh endpoint as a peer, waits for the node's subscription to the depth
topic in the liveliness graph, then plays a bag's depth, CameraInfo and colour messages like
`ros2 bag play` one frame at a time: each frame waits for the node's diagnostics before the
next goes out (no frame is dropped, so the results can be compared with a replay of the same
bag). With --bad it sends three messages the node must refuse and go on: bytes that are no
CDR at all and a depth Image in an encoding it does not read (before the bag), and the bag's
first depth image again after its last (older than the frame before it: out of order).

    ros2_live_peer.py BAG --listen tcp/127.0.0.1:PORT --out RESULT.json
                      [--frames N] [--compare REPLAY.mcap] [--bad] [--domain N]
                      [--rate HZ [--loops N]] [--announce-only SECONDS] [--listen-only N]

With --rate it plays like a live camera instead: HZ frames a second whatever the node does,
each stamped with the time it is sent (so the node's "from stamp" latency is the wire's and
its own), the bag looped N times. With --announce-only it only announces its camera topics
in the graph for that long (for `deformstream info ros2://`), and writes nothing. With
--listen-only it plays nothing (BAG is not read) and waits for N frames' results (`run BAG
--publish`).

Exits non-zero with a message on any failure; RESULT.json holds what it saw.
"""
import argparse
import json
import sys
import threading
import time
from pathlib import Path

import zenoh
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from zenoh.ext import Int64, UInt8, z_deserialize

DEPTH, INFO, COLOR = "/camera/depth/image_raw", "/camera/depth/camera_info", "/camera/color/image_raw"
RESULTS = {
    "/deformstream/scan": "sensor_msgs/msg/PointCloud2",
    "/deformstream/template": "sensor_msgs/msg/PointCloud2",
    "/deformstream/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/tf": "tf2_msgs/msg/TFMessage",
}
TS = get_typestore(Stores.ROS2_JAZZY)


def fail(message):
    print(f"ros2_live_peer: FAIL: {message}", file=sys.stderr)
    sys.exit(1)


def dds_name(msgtype):
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def key(domain, topic, msgtype):
    return f"{domain}/{topic.strip('/')}/{dds_name(msgtype)}/{TS.hash_rihs01(msgtype)}"


class Results:
    """Every result sample, by topic, with its attachment decoded by zenoh's deserialiser."""

    def __init__(self):
        self.lock = threading.Lock()
        self.by_topic = {t: [] for t in RESULTS}
        self.diag = threading.Condition(self.lock)

    def on_sample(self, topic, sample):
        # Kept raw: decoding 10,000-point clouds in Python here would hold up zenoh's reader
        # and make the node drop what it sends (as rmw_zenoh does for a slow subscriber).
        att = sample.attachment
        if att is None:
            fail(f"{topic}: a sample without rmw_zenoh's attachment")
        seq, stamp_ns, gid = z_deserialize(tuple[Int64, Int64, list[UInt8]], att)
        if len(gid) != 16:
            fail(f"{topic}: publisher id of {len(gid)} bytes (rmw_zenoh: 16)")
        raw = sample.payload.to_bytes()
        diag = topic == "/deformstream/diagnostics"
        msg = TS.deserialize_cdr(raw, RESULTS[topic]) if diag else raw
        with self.lock:
            self.by_topic[topic].append((int(seq), int(stamp_ns), bytes(gid), msg))
            if diag:
                self.diag.notify_all()

    def decode_all(self):
        with self.lock:
            for topic, got in self.by_topic.items():
                self.by_topic[topic] = [(s, t, g, m if not isinstance(m, bytes) else TS.deserialize_cdr(m, RESULTS[topic]))
                                        for s, t, g, m in got]

    def diagnostics(self):
        with self.lock:
            return len(self.by_topic["/deformstream/diagnostics"])


def wait_for_node(session, domain, timeout_s):
    """The node's liveliness tokens once its depth subscription is in the graph."""
    until = time.time() + timeout_s
    while time.time() < until:
        keys = [str(r.ok.key_expr) for r in session.liveliness().get(f"@ros2_lv/{domain}/**") if r.ok]
        subs = [k for k in keys if k.split("/")[5] == "MS" and k.split("/")[9] == DEPTH.replace("/", "%")]
        if subs:
            return keys
        time.sleep(0.2)
    fail(f"no node subscribed to {DEPTH} within {timeout_s} s (liveliness @ros2_lv/{domain}/**)")


def check_tokens(keys, domain):
    """The node's graph entries as rmw_zenoh parses them: NN, MS for its inputs, MP for the
    results, each with its type and the type's RIHS01 hash."""
    parts = [k.split("/") for k in keys]
    nodes = [p for p in parts if p[5] == "NN" and p[8] == "deformstream"]
    if len(nodes) != 1 or len(nodes[0]) != 9:
        fail(f"expected one NN token of node 'deformstream', got {keys}")
    zid = nodes[0][2]
    pubs = {p[9].replace("%", "/"): p for p in parts if p[5] == "MP" and p[2] == zid}
    for topic, msgtype in RESULTS.items():
        p = pubs.get(topic)
        if p is None:
            fail(f"no MP token for {topic}: {sorted(pubs)}")
        if len(p) != 13 or p[10] != dds_name(msgtype) or p[11] != TS.hash_rihs01(msgtype):
            fail(f"MP token of {topic}: {'/'.join(p)} (expected type {dds_name(msgtype)} {TS.hash_rihs01(msgtype)})")
        if len(p[12].split(":")) != 6:
            fail(f"MP token of {topic}: QoS '{p[12]}' is not rmw_zenoh's 6-part form")
    if nodes[0][6:8] != ["%", "%"]:
        fail(f"NN token {'/'.join(nodes[0])}: enclave and namespace should be '/' mangled as '%'")
    subs = {p[9].replace("%", "/"): p for p in parts if p[5] == "MS" and p[2] == zid}
    for topic, msgtype in [(DEPTH, "sensor_msgs/msg/Image"), (INFO, "sensor_msgs/msg/CameraInfo")]:
        p = subs.get(topic)
        if p is None:
            fail(f"the node subscribes to {sorted(subs)}, expected {DEPTH} and {INFO}")
        if p[10] != dds_name(msgtype) or p[11] != TS.hash_rihs01(msgtype):
            fail(f"MS token of {topic}: {'/'.join(p)} (expected type {dds_name(msgtype)} {TS.hash_rihs01(msgtype)})")
    return zid


def bag_frames(path):
    """Per depth message: the CameraInfo and the colour message nearest it in time (raw CDR)."""
    with AnyReader([Path(path)], default_typestore=TS) as reader:
        by_topic = {DEPTH: [], INFO: [], COLOR: []}
        conns = [c for c in reader.connections if c.topic in by_topic]
        for conn, t, raw in reader.messages(connections=conns):
            by_topic[conn.topic].append((t, raw, conn.msgtype))

    def nearest(topic, t):
        near = [m for m in by_topic[topic] if abs(m[0] - t) <= 20_000_000]
        m = min(near, key=lambda m: abs(m[0] - t), default=None)
        return None if m is None else (m[1], m[2])

    return [(t, raw, nearest(INFO, t), nearest(COLOR, t)) for t, raw, _ in by_topic[DEPTH]]


def play_paced(a, frames, put, next_seq, results):
    """Like a camera: a frame every 1/rate s, stamped now, whether or not the node keeps up."""
    period = 1.0 / a.rate
    # Decoded once: restamping is then a header rewrite, not a decode per frame.
    decoded = [(TS.deserialize_cdr(d, "sensor_msgs/msg/Image"),
                None if i is None else (TS.deserialize_cdr(i[0], i[1]), i[1]),
                None if c is None else (TS.deserialize_cdr(c[0], c[1]), c[1])) for _, d, i, c in frames]
    # The first frame starts the cold start; give the model time to load first.
    next_at = time.time()
    for loop in range(a.loops):
        for depth, info, color in decoded:
            now = time.time()
            if now < next_at:
                time.sleep(next_at - now)
            ns = time.time_ns()
            for m, topic in ((info, INFO), (color, COLOR)):
                if m is not None:
                    m[0].header.stamp.sec, m[0].header.stamp.nanosec = ns // 10**9, ns % 10**9
                    put(topic, m[1], bytes(TS.serialize_cdr(m[0], m[1])), next_seq(topic))
            depth.header.stamp.sec, depth.header.stamp.nanosec = ns // 10**9, ns % 10**9
            put(DEPTH, "sensor_msgs/msg/Image", bytes(TS.serialize_cdr(depth, "sensor_msgs/msg/Image")),
                next_seq(DEPTH))
            next_at += period
    time.sleep(2.0)


def cloud_points(msg):
    names = [f.name for f in msg.fields]
    return names, bytes(msg.data)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("bag")
    ap.add_argument("--listen", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, default=0)
    ap.add_argument("--compare")
    ap.add_argument("--bad", action="store_true")
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--rate", type=float, default=0)
    ap.add_argument("--loops", type=int, default=1)
    ap.add_argument("--announce-only", type=float, default=0)
    ap.add_argument("--listen-only", type=int, default=0)
    a = ap.parse_args()

    # Listening only, nothing is played: BAG is not read.
    frames = [] if a.listen_only else bag_frames(a.bag)
    if a.frames:
        frames = frames[: a.frames]
    if not frames and not a.listen_only:
        fail(f"{a.bag}: no {DEPTH} messages")

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([a.listen]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    results = Results()
    subs = [session.declare_subscriber(key(a.domain, t, ty), (lambda t: lambda s: results.on_sample(t, s))(t))
            for t, ty in RESULTS.items()]
    # Announced like a camera driver's publishers.
    my_zid = str(session.zid())
    tokens = [session.liveliness().declare_token(
        f"@ros2_lv/{a.domain}/{my_zid}/0/{i + 1}/MP/%/%/camera/{t.replace('/', '%')}/{dds_name(ty)}/{TS.hash_rihs01(ty)}/2::,5:,:,:,,")
        for i, (t, ty) in enumerate([(DEPTH, "sensor_msgs/msg/Image"), (INFO, "sensor_msgs/msg/CameraInfo")])]
    if a.announce_only:
        time.sleep(a.announce_only)
        session.close()
        return
    if a.listen_only:
        with results.diag:
            if not results.diag.wait_for(lambda: len(results.by_topic["/deformstream/diagnostics"]) >= a.listen_only, 120):
                fail(f"diagnostics of {results.diagnostics()} frames within 120 s, expected {a.listen_only}")
        frames, zid = [], None
    else:
        keys = wait_for_node(session, a.domain, 120)
        zid = check_tokens(keys, a.domain)
    # Give the node's subscribers time to reach this peer's routing table.
    time.sleep(0.5)

    pubs = {}

    def put(topic, msgtype, raw, seq):
        k = key(a.domain, topic, msgtype)
        if k not in pubs:
            # Blocking, not dropping, when the link is busy: frame by frame nothing may be lost.
            cc = zenoh.CongestionControl.DROP if a.rate else zenoh.CongestionControl.BLOCK
            pubs[k] = session.declare_publisher(k, congestion_control=cc)
        att = (seq.to_bytes(8, "little", signed=True) + time.time_ns().to_bytes(8, "little")
               + bytes([16]) + bytes(range(16)))
        pubs[k].put(bytes(raw), attachment=att)

    seqs = {}

    def next_seq(topic):
        seqs[topic] = seqs.get(topic, 0) + 1
        return seqs[topic]

    sent_bad = 0
    if a.bad:
        # Not CDR at all, then a depth image in an encoding the node does not read (rgb8).
        put(DEPTH, "sensor_msgs/msg/Image", b"\x00\x01\x02", next_seq(DEPTH))
        Img = TS.types["sensor_msgs/msg/Image"]
        Header = TS.types["std_msgs/msg/Header"]
        Time = TS.types["builtin_interfaces/msg/Time"]
        import numpy as np
        wrong = Img(header=Header(stamp=Time(sec=1, nanosec=0), frame_id="camera"), height=2, width=2,
                    encoding="rgb8", is_bigendian=0, step=6, data=np.zeros(12, dtype=np.uint8))
        put(DEPTH, "sensor_msgs/msg/Image", TS.serialize_cdr(wrong, "sensor_msgs/msg/Image"), next_seq(DEPTH))
        sent_bad = 2
        time.sleep(0.5)
        if results.diagnostics() != 0:
            fail("the node answered a message it should have refused")

    started = time.time()
    resent = 0
    if a.rate:
        play_paced(a, frames, put, next_seq, results)
        frames = frames * a.loops
    for i, (t, depth, info, color) in enumerate([] if a.rate else frames):
        # The first frame loads the model and starts the cold start, which runs in the
        # background: the frames sent meanwhile go out unregistered ("searching"). Each later
        # frame is sent again until it is registered, so frames 1… are registered as a replay
        # registers them (each warm-started from the frame before).
        until = time.time() + 120
        while True:
            if info is not None:
                put(INFO, info[1], info[0], next_seq(INFO))
            if color is not None:
                put(COLOR, color[1], color[0], next_seq(COLOR))
            put(DEPTH, "sensor_msgs/msg/Image", depth, next_seq(DEPTH))
            with results.diag:
                seen = len(results.by_topic["/deformstream/diagnostics"])
                if not results.diag.wait_for(
                        lambda: len(results.by_topic["/deformstream/diagnostics"]) > seen,
                        max(until - time.time(), 0)):
                    fail(f"no diagnostics for frame {i} within 120 s")
                last = results.by_topic["/deformstream/diagnostics"][-1][3].status[0]
            if i == 0 or last.message != "searching":
                break
            if time.time() > until:
                fail(f"frame {i} still unregistered after 120 s")
            resent += 1
            time.sleep(0.1)
    elapsed = time.time() - started
    if a.bad and not a.rate and len(frames) > 1:
        # The first frame again: older than the last, so out of order and refused.
        seen = results.diagnostics()
        put(DEPTH, "sensor_msgs/msg/Image", frames[0][1], next_seq(DEPTH))
        sent_bad += 1
        time.sleep(1.0)
        if results.diagnostics() != seen:
            fail("the node answered a depth image older than the frame before it")
    time.sleep(0.5)

    results.decode_all()
    out = {"frames_sent": len(frames), "resent": resent, "bad_sent": sent_bad, "node_zid": zid, "seconds": elapsed,
           "topics": {t: len(v) for t, v in results.by_topic.items()}}
    with results.lock:
        for topic, got in results.by_topic.items():
            seq = [s for s, _, _, _ in got]
            if seq != sorted(set(seq)):
                fail(f"{topic}: sequence numbers {seq} not increasing")
            # Frame by frame nothing may be lost; played like a camera (zenoh drops what a
            # slow subscriber cannot take, as rmw_zenoh does for keep-last topics) gaps count.
            lost = (seq[-1] - seq[0] + 1 - len(seq)) if seq else 0
            out.setdefault("lost", {})[topic] = lost
            if lost and not a.rate:
                fail(f"{topic}: sequence numbers {seq} are not consecutive")
            if len({g for _, _, g, _ in got}) > 1:
                fail(f"{topic}: more than one publisher id")
        diags = results.by_topic["/deformstream/diagnostics"]
        names = [dict((kv.key, kv.value) for kv in m.status[0].values)["frame"] for _, _, _, m in diags]
        out["diagnostic_frames"] = names
        out["levels"] = [int(m.status[0].level) for _, _, _, m in diags]
        scans = results.by_topic["/deformstream/scan"]
        if scans:
            names, _ = cloud_points(scans[0][3])
            out["scan_fields"] = names
            import numpy as np
            dt = np.dtype({"names": ["x", "y", "z", "rgb", "vertex", "distance"],
                           "formats": ["<f4", "<f4", "<f4", "<f4", "<u4", "<f4"],
                           "offsets": [0, 4, 8, 12, 16, 20], "itemsize": scans[0][3].point_step})
            pts = np.frombuffer(bytes(scans[-1][3].data), dtype=dt)
            out["scan_points_last"] = int(len(pts))
            out["scan_median_distance_mm_last"] = float(np.median(pts["distance"]) * 1000)
        tfs = results.by_topic["/tf"]
        if tfs:
            tr = tfs[-1][3].transforms[0]
            out["tf_frames"] = [tr.header.frame_id, tr.child_frame_id]
            out["tf_children_last"] = sorted(t.child_frame_id for t in tfs[-1][3].transforms)
        # Same frames, same order: the live results are the replay's, bit for bit.
        if a.compare:
            with AnyReader([Path(a.compare)], default_typestore=TS) as reader:
                conns = [c for c in reader.connections if c.topic == "/deformstream/template"]
                replay = [TS.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages(connections=conns)]
            live = [m for _, _, _, m in results.by_topic["/deformstream/template"]]
            # The replay registers frame 0 too; live, frame 0 is the background cold start's.
            replay = replay[len(replay) - len(live):] if len(live) <= len(replay) else replay
            out["compared"] = min(len(replay), len(live))
            out["identical"] = sum(bytes(r.data) == bytes(l.data) for r, l in zip(replay, live))
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1)
    for s in subs:
        s.undeclare()
    for t in tokens:
        t.undeclare()
    session.close()
    print(f"ros2_live_peer: {len(frames)} frames played, results {out['topics']}")


if __name__ == "__main__":
    main()
