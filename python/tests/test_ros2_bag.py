"""`oneocc predict --mcap` output read by another MCAP / ROS 2 implementation (Foxglove's
`mcap-ros2-support`, what Foxglove and ROS 2 tooling use): every cloud and picture decodes
with the schemas it carries, stamped as its input. Needs `target/release/oneocc` (built by
`cargo xtask test`)."""
from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from oneocc_ref import train as T  # noqa: E402
from mcap_ros2.reader import read_ros2_messages  # noqa: E402

BAG = Path(__file__).resolve().parents[2] / "tests" / "data" / "mcap" / "h3o_frames.mcap"


def test_the_output_bag_opens_in_the_ros2_mcap_reader():
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "out.mcap"
        r = subprocess.run([str(T.DEFAULT_BIN), "predict", "--backend", "cpu", "--mcap", str(BAG),
                            "--topic", "/camera/image/compressed", "--out", str(out),
                            "--frame-id", "base_link"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        stamps_in = [(m.ros_msg.header.stamp.sec, m.ros_msg.header.stamp.nanosec)
                     for m in read_ros2_messages(str(BAG), topics=["/camera/image/compressed"])]
        clouds = list(read_ros2_messages(str(out), topics=["/oneocc/occupancy"]))
        pictures = list(read_ros2_messages(str(out), topics=["/oneocc/picture"]))
        assert len(clouds) == len(pictures) == len(stamps_in) == 2
        for c, p, stamp in zip(clouds, pictures, stamps_in):
            cloud = c.ros_msg
            assert c.schema.name == "sensor_msgs/msg/PointCloud2"
            assert (cloud.header.stamp.sec, cloud.header.stamp.nanosec) == stamp
            assert cloud.header.frame_id == "base_link"
            assert [(f.name, f.offset, f.datatype) for f in cloud.fields] == [
                ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("label", 12, 2)]
            assert cloud.height == 1 and cloud.width > 1000
            assert len(cloud.data) == cloud.width * cloud.point_step == cloud.row_step
            labels = bytes(cloud.data[12::16])
            assert 0 not in labels and max(labels) <= 10
            assert p.ros_msg.format == "png" and bytes(p.ros_msg.data[:8]) == b"\x89PNG\r\n\x1a\n"
