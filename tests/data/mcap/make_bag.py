"""Writes `h3o_frames.mcap`, the ROS 2 bag the tests read through `oneocc predict --mcap`: made
by another MCAP implementation (Foxglove's Python `mcap` + `mcap-ros2-support`, zstd chunks).
Two full-sphere panoramas of the synthetic H3O val split at 256x128 as
`sensor_msgs/msg/CompressedImage` (PNG) on `/camera/image/compressed`, and the first again as
`sensor_msgs/msg/Image` (bgr8) on `/camera/image_raw`.

    pip install mcap mcap-ros2-support pillow
    python tests/data/mcap/make_bag.py data/h3o-syn/val/seq_0000/panorama_rgb
"""
import io
import sys
from pathlib import Path

from mcap_ros2.writer import Writer
from PIL import Image

HEADER = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
COMPRESSED = "std_msgs/Header header\nstring format\nuint8[] data\n" + HEADER
RAW = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
       "uint32 step\nuint8[] data\n" + HEADER)


def main(frames: Path) -> None:
    images = [Image.open(p).convert("RGB").resize((256, 128), Image.BILINEAR)
              for p in sorted(frames.glob("*.png"))[:2]]
    out = Path(__file__).with_name("h3o_frames.mcap")
    with out.open("wb") as f:
        w = Writer(f)
        compressed = w.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED)
        raw = w.register_msgdef("sensor_msgs/msg/Image", RAW)
        for i, img in enumerate(images):
            png = io.BytesIO()
            img.save(png, format="PNG")
            stamp = {"sec": 1700000000 + i, "nanosec": 250000000}
            t = (1700000000 + i) * 10**9 + 250000000
            w.write_message("/camera/image/compressed", compressed,
                            {"header": {"stamp": stamp, "frame_id": "camera"}, "format": "png",
                             "data": png.getvalue()}, log_time=t, publish_time=t)
        bgr = images[0].tobytes("raw", "BGR")
        w.write_message("/camera/image_raw", raw,
                        {"header": {"stamp": {"sec": 1700000000, "nanosec": 250000000}, "frame_id": "camera"},
                         "height": 128, "width": 256, "encoding": "bgr8", "is_bigendian": 0, "step": 256 * 3,
                         "data": bgr}, log_time=1700000000250000000, publish_time=1700000000250000000)
        w.finish()
    for i, img in enumerate(images):
        img.save(out.with_name(f"frame{i}.png"))
    print(f"wrote {out} ({out.stat().st_size} bytes)")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
