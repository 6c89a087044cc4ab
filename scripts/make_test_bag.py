#!/usr/bin/env python3
"""Writes a ROS 2 bag (rosbag2 layout: metadata.yaml + MCAP storage) from a deformstream
TUM-layout recording with `rosbags` (or, with --writer mcap, a bare .mcap file with Foxglove's
`mcap-ros2-support`, chunk CRCs on and compression as chosen), implementations independent of
deformstream: the depth
PNGs as sensor_msgs/Image 16UC1 (millimetres, REP 118) or 32FC1 (metres), the camera.toml
intrinsics as sensor_msgs/CameraInfo, the colour JPEGs as rgb8 Images. Used by the tests of
`deformstream run BAG`.

    make_test_bag.py RECORDING OUT [--frames N] [--encoding 16UC1|32FC1] [--no-camera-info]
                     [--writer rosbags|mcap] [--compression none|zstd|lz4] [--second-depth]
                     [--split N] [--shuffle SEED]
"""
import argparse
import tomllib
from pathlib import Path

import numpy as np
from PIL import Image as PilImage
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

DEPTH, INFO, COLOR = "/camera/depth/image_raw", "/camera/depth/camera_info", "/camera/color/image_raw"
ALIGNED = "/camera/aligned_depth_to_color/image_raw"
POINTS = "/camera/depth/points"


class RosbagsBag:
    """A rosbag2 folder through rosbags' Writer."""

    def __init__(self, out, ts):
        self.ts, self.w = ts, Writer(out, version=8, storage_plugin=StoragePlugin.MCAP)

    def part(self, _):
        pass

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *exc):
        self.w.close()

    def add_connection(self, topic, msgtype):
        return self.w.add_connection(topic, msgtype, typestore=self.ts)

    def write(self, conn, ns, msg):
        self.w.write(conn, ns, self.ts.serialize_cdr(msg, msg.__msgtype__))


class McapBag:
    """A bare .mcap file through mcap-ros2-support's Writer (its own CDR encoder), or with
    `split` > 1 a rosbag2 folder of that many parts, each a complete MCAP file."""

    def __init__(self, out, ts, compression, split=1):
        from mcap.writer import CompressionType
        from mcap_ros2.writer import Writer as McapWriter
        kind = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                "lz4": CompressionType.LZ4}[compression]
        out = Path(out)
        if split > 1:
            out.mkdir(parents=True, exist_ok=True)
            paths = [out / f"{out.name}_{k}.mcap" for k in range(split)]
            (out / "metadata.yaml").write_text(
                "rosbag2_bagfile_information:\n  storage_identifier: mcap\n  relative_file_paths:\n"
                + "".join(f"  - {p.name}\n" for p in paths))
        else:
            paths = [out]
        self.ts, self.files = ts, [open(p, "wb") for p in paths]
        self.writers = [McapWriter(f, compression=kind, enable_crcs=True) for f in self.files]
        self.schemas = [{} for _ in self.writers]
        self.k = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        for w, f in zip(self.writers, self.files):
            w.finish()
            f.close()

    def part(self, k):
        self.k = k

    def add_connection(self, topic, msgtype):
        return topic, msgtype

    def write(self, conn, ns, msg):
        topic, msgtype = conn
        schemas = self.schemas[self.k]
        if msgtype not in schemas:
            text, _ = self.ts.generate_msgdef(msgtype, ros_version=2)
            schemas[msgtype] = self.writers[self.k].register_msgdef(msgtype, text)
        self.writers[self.k].write_message(topic, schemas[msgtype], as_dict(msg),
                                           log_time=ns, publish_time=ns)


def as_dict(msg):
    """A rosbags message as the nested dicts mcap-ros2-support encodes."""
    if hasattr(msg, "__msgtype__"):
        return {k: as_dict(getattr(msg, k)) for k in msg.__dataclass_fields__}
    if isinstance(msg, np.ndarray):
        return msg.tobytes() if msg.dtype == np.uint8 else msg.tolist()
    return msg


def open_bag(a, ts):
    if a.writer == "rosbags":
        return RosbagsBag(a.out, ts)
    return McapBag(a.out, ts, a.compression, a.split)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("recording", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--encoding", default="16UC1", choices=["16UC1", "32FC1"])
    ap.add_argument("--no-camera-info", action="store_true")
    ap.add_argument("--points", action="store_true",
                    help="PointCloud2 on /camera/depth/points (organised, x y z rgb) instead of depth images")
    ap.add_argument("--compressed-color", action="store_true",
                    help="colour as the recording's JPEG bytes in a CompressedImage on .../compressed")
    ap.add_argument("--second-depth", action="store_true",
                    help="the depth again on /camera/aligned_depth_to_color/image_raw (as RealSense bags have)")
    ap.add_argument("--writer", default="rosbags", choices=["rosbags", "mcap"])
    ap.add_argument("--compression", default="none", choices=["none", "zstd", "lz4"])
    ap.add_argument("--shuffle", type=int, metavar="SEED",
                    help="write the frames in a shuffled order (each with its own log time and stamps)")
    ap.add_argument("--split", type=int, default=1,
                    help="with --writer mcap: a rosbag2 folder of this many .mcap parts (OUT_0.mcap, ...)")
    a = ap.parse_args()

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    cam = tomllib.loads((a.recording / "camera.toml").read_text())
    rows = [l.split() for l in (a.recording / "associations.txt").read_text().splitlines()
            if l.strip() and not l.startswith("#")][: a.frames]

    def header(t, frame):
        sec = int(t)
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9))),
            frame_id=frame)

    def image(t, frame, arr, encoding):
        h, w = arr.shape[:2]
        data = np.ascontiguousarray(arr).view(np.uint8).reshape(-1)
        return T["sensor_msgs/msg/Image"](header=header(t, frame), height=h, width=w,
                                           encoding=encoding, is_bigendian=0,
                                           step=data.size // h, data=data)

    def cloud(t, mm, rgb_img, cam):
        h, w = mm.shape
        v, u = np.mgrid[0:h, 0:w].astype(np.float32)
        z = np.where(mm > 0, mm.astype(np.float32) / 1000.0, np.nan)
        x = (u - cam["cx"]) * z / cam["fx"]
        y = (v - cam["cy"]) * z / cam["fy"]
        packed = ((rgb_img[..., 0].astype(np.uint32) << 16) | (rgb_img[..., 1].astype(np.uint32) << 8)
                  | rgb_img[..., 2].astype(np.uint32)).view(np.float32)
        rec = np.zeros((h, w), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")])
        rec["x"], rec["y"], rec["z"], rec["rgb"] = x, y, z, packed
        F = T["sensor_msgs/msg/PointField"]
        fields = [F(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(["x", "y", "z", "rgb"])]
        return T["sensor_msgs/msg/PointCloud2"](
            header=header(t, "camera_depth_optical_frame"), height=h, width=w, fields=fields,
            is_bigendian=False, point_step=16, row_step=16 * w,
            data=rec.reshape(-1).view(np.uint8), is_dense=False)

    # A start time like a real bag's (Unix seconds), so stamps are not near zero.
    t0 = 1_766_000_000.0
    with open_bag(a, ts) as bag:
        depth_c = bag.add_connection(POINTS if a.points else DEPTH,
                                     "sensor_msgs/msg/PointCloud2" if a.points else "sensor_msgs/msg/Image")
        info_c = None if a.no_camera_info else bag.add_connection(
            INFO, "sensor_msgs/msg/CameraInfo")
        color_c = (bag.add_connection(COLOR + "/compressed", "sensor_msgs/msg/CompressedImage")
                   if a.compressed_color else bag.add_connection(COLOR, "sensor_msgs/msg/Image"))
        aligned_c = bag.add_connection(ALIGNED, "sensor_msgs/msg/Image") if a.second_depth else None
        order = list(enumerate(rows))
        if a.shuffle is not None:
            import random
            random.Random(a.shuffle).shuffle(order)
        for i, (rgb_t, rgb_f, depth_t, depth_f) in order:
            bag.part(i * a.split // len(rows))
            t = t0 + float(depth_t)
            ns = int(round(t * 1e9))
            mm = np.asarray(PilImage.open(a.recording / depth_f)).astype(np.uint16)
            scale = cam["depth_scale_per_metre"] / 1000.0
            mm = np.round(mm / scale).astype(np.uint16) if scale != 1.0 else mm
            if a.encoding == "16UC1":
                depth = image(t, "camera_depth_optical_frame", mm.astype("<u2"), "16UC1")
            else:
                metres = np.where(mm > 0, mm.astype(np.float32) / 1000.0, np.nan).astype("<f4")
                depth = image(t, "camera_depth_optical_frame", metres, "32FC1")
            if a.points:
                rgb_img = np.asarray(PilImage.open(a.recording / rgb_f).convert("RGB"))
                depth = cloud(t, mm, rgb_img, cam)
            bag.write(depth_c, ns, depth)
            if aligned_c is not None:
                bag.write(aligned_c, ns, depth)
            if info_c is not None:
                k = np.array([cam["fx"], 0, cam["cx"], 0, cam["fy"], cam["cy"], 0, 0, 1], float)
                p = np.array([cam["fx"], 0, cam["cx"], 0, 0, cam["fy"], cam["cy"], 0, 0, 0, 1, 0], float)
                info = T["sensor_msgs/msg/CameraInfo"](
                    header=header(t, "camera_depth_optical_frame"), height=cam["height"],
                    width=cam["width"], distortion_model="plumb_bob", d=np.zeros(5), k=k,
                    r=np.eye(3).reshape(-1), p=p, binning_x=0, binning_y=0,
                    roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0,
                                                              width=0, do_rectify=False))
                bag.write(info_c, ns, info)
            if a.points:
                continue
            if a.compressed_color:
                jpeg = np.frombuffer((a.recording / rgb_f).read_bytes(), dtype=np.uint8)
                color = T["sensor_msgs/msg/CompressedImage"](
                    header=header(t0 + float(rgb_t), "camera_color_optical_frame"),
                    format="jpeg", data=jpeg)
                bag.write(color_c, int(round((t0 + float(rgb_t)) * 1e9)), color)
                continue
            rgb = np.asarray(PilImage.open(a.recording / rgb_f).convert("RGB"))
            color = image(t0 + float(rgb_t), "camera_color_optical_frame", rgb, "rgb8")
            bag.write(color_c, int(round((t0 + float(rgb_t)) * 1e9)), color)
    print(f"wrote {a.out} ({len(rows)} frames, depth {a.encoding})")


if __name__ == "__main__":
    main()
