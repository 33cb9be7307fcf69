"""The pose callback of a ROS 2 node, without ROS: image messages' arrays in, poses out.

A node subscribes to the colour image, the aligned depth image and the camera info (and,
optionally, a label image from a segmenter), synchronises them and calls `PoseCallback`:

    import rclpy, message_filters
    from sensor_msgs.msg import Image, CameraInfo
    cb = PoseCallback(cfpose.Estimator("runs/demo/run"))
    subs = [message_filters.Subscriber(node, Image, "/camera/color/image_raw"),
            message_filters.Subscriber(node, Image, "/camera/aligned_depth_to_color/image_raw"),
            message_filters.Subscriber(node, CameraInfo, "/camera/color/camera_info")]
    sync = message_filters.ApproximateTimeSynchronizer(subs, 5, 0.02)
    sync.registerCallback(lambda rgb, depth, info: publish(cb(rgb, depth, info)))

Only the messages' fields are read (`height`, `width`, `encoding`, `step`, `data`, `k`), so
anything with those fields works: the test passes plain namespaces.
"""

from dataclasses import dataclass

import numpy as np

import cfpose

# sensor_msgs/Image encodings this callback reads, as (dtype, channels).
ENCODINGS = {
    "rgb8": (np.uint8, 3),
    "bgr8": (np.uint8, 3),
    "mono8": (np.uint8, 1),
    "16UC1": (np.uint16, 1),
    "mono16": (np.uint16, 1),
    "32FC1": (np.float32, 1),
}
# RealSense and most ROS depth drivers publish 16UC1 in millimetres.
ROS_DEPTH_SCALE_MM = 1.0


def image_to_array(msg) -> np.ndarray:
    """A sensor_msgs/Image as an (H, W) or (H, W, 3) array (RGB channel order)."""
    if msg.encoding not in ENCODINGS:
        raise ValueError(f"image encoding {msg.encoding!r}: expected one of {sorted(ENCODINGS)}")
    dtype, ch = ENCODINGS[msg.encoding]
    itemsize = np.dtype(dtype).itemsize
    row = np.frombuffer(bytes(msg.data), dtype=np.uint8).reshape(msg.height, msg.step)
    pixels = row[:, : msg.width * ch * itemsize].copy().view(dtype)
    if getattr(msg, "is_bigendian", False) and itemsize > 1:
        pixels = pixels.byteswap()
    img = pixels.reshape(msg.height, msg.width, ch) if ch > 1 else pixels.reshape(msg.height, msg.width)
    return np.ascontiguousarray(img[..., ::-1]) if msg.encoding == "bgr8" else img


@dataclass
class PoseStamped:
    """geometry_msgs/Pose fields: position (metres) and orientation (x, y, z, w)."""

    obj_id: int
    name: str
    position: tuple
    orientation_xyzw: tuple
    confidence: float


class PoseCallback:
    """Calls the estimator on synchronised colour, depth and camera-info messages."""

    def __init__(self, estimator: "cfpose.Estimator", depth_scale_mm: float = ROS_DEPTH_SCALE_MM):
        self.estimator = estimator
        self.depth_scale_mm = depth_scale_mm

    def __call__(self, rgb_msg, depth_msg, info_msg, labels_msg=None) -> list:
        rgb = image_to_array(rgb_msg)
        depth = image_to_array(depth_msg)
        K = np.asarray(info_msg.k, dtype=np.float64).reshape(3, 3)
        labels = image_to_array(labels_msg) if labels_msg is not None else None
        scale = self.depth_scale_mm if depth.dtype == np.uint16 else None
        poses = self.estimator.estimate(rgb, depth, K, labels, depth_scale=scale)
        out = []
        for p in poses.objects:
            w, x, y, z = p.quaternion_wxyz
            out.append(PoseStamped(p.obj_id, p.name, tuple(p.t), (x, y, z, w), p.confidence))
        return out
