"""Poses on one RGB-D frame read with Pillow, drawn onto the image.

    python examples/python/predict_frame.py --weights runs/demo/run \
        --rgb frame.png --depth frame_depth.png --camera camera.json \
        [--masks labels.png] [--depth-scale 1.0] --out overlay.png

`camera.json` is BOP's (`fx, fy, cx, cy`, optionally `depth_scale`: mm per raw depth unit);
`labels.png` a label image whose pixel values are object ids (without it the weights'
segmentation network finds the objects). Prints one line per object and writes the overlay:
the object's model points projected with its pose, and its axes (x red, y green, z blue).
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

import cfpose

AXIS_LENGTH_M = 0.05
POINT_RADIUS_PX = 1
# One colour per object id, cycled.
PALETTE = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48),
           (145, 30, 180), (70, 240, 240), (240, 50, 230), (210, 245, 60)]


def camera_matrix(camera: dict) -> np.ndarray:
    if "cam_K" in camera:
        return np.asarray(camera["cam_K"], dtype=np.float64).reshape(3, 3)
    return np.array([[camera["fx"], 0, camera["cx"]], [0, camera["fy"], camera["cy"]], [0, 0, 1.0]])


def project(K: np.ndarray, points_cam: np.ndarray) -> np.ndarray:
    uvw = points_cam @ K.T
    return uvw[:, :2] / uvw[:, 2:3]


def draw(rgb: np.ndarray, K: np.ndarray, poses: "cfpose.FramePoses", est: "cfpose.Estimator") -> Image.Image:
    img = Image.fromarray(rgb)
    d = ImageDraw.Draw(img)
    for obj in poses.objects:
        colour = PALETTE[(obj.obj_id - 1) % len(PALETTE)]
        pts = est.object_points(obj.obj_id)
        if pts is not None:
            for u, v in project(K, obj.pose.transform(pts)):
                d.ellipse([u - POINT_RADIUS_PX, v - POINT_RADIUS_PX, u + POINT_RADIUS_PX, v + POINT_RADIUS_PX], fill=colour)
        axes = obj.pose.transform(np.vstack([np.zeros(3), AXIS_LENGTH_M * np.eye(3)]))
        origin, *ends = project(K, axes)
        for end, c in zip(ends, [(255, 0, 0), (0, 255, 0), (0, 0, 255)]):
            d.line([tuple(origin), tuple(end)], fill=c, width=2)
        d.text(tuple(origin + 4), f"{obj.name} {obj.confidence:.2f}", fill=colour)
    return img


def main(argv=None) -> "cfpose.FramePoses":
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", required=True)
    ap.add_argument("--rgb", required=True)
    ap.add_argument("--depth", required=True)
    ap.add_argument("--camera", required=True)
    ap.add_argument("--masks", help="label PNG (pixel = object id)")
    ap.add_argument("--depth-scale", type=float, help="mm per raw depth unit")
    ap.add_argument("--out", default="overlay.png")
    a = ap.parse_args(argv)

    camera = json.loads(Path(a.camera).read_text())
    K = camera_matrix(camera)
    rgb = np.asarray(Image.open(a.rgb).convert("RGB"))
    depth = np.asarray(Image.open(a.depth)).astype(np.uint16)
    masks = np.asarray(Image.open(a.masks)) if a.masks else None
    scale = a.depth_scale if a.depth_scale is not None else camera.get("depth_scale", 1.0)

    est = cfpose.Estimator(a.weights)
    poses = est.estimate(rgb, depth, K, masks, depth_scale=scale)
    for obj in poses.objects:
        t = obj.t
        print(f"{obj.obj_id:3d} {obj.name:24s} t = [{t[0]:+.3f} {t[1]:+.3f} {t[2]:+.3f}] m  confidence {obj.confidence:.2f}")
    for lost in poses.lost:
        print(f"{lost.obj_id:3d} lost: {lost.reason}")
    draw(rgb, K, poses, est).save(a.out)
    print(f"{len(poses.objects)} objects in {poses.timings_ms['total']:.0f} ms -> {a.out}")
    return poses


if __name__ == "__main__":
    main(sys.argv[1:])
