"""The examples in examples/python run on a generated frame and say what the package says."""

import importlib.util
import types
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import cfpose
from conftest import REPO, camera_json

EXAMPLES = REPO / "examples" / "python"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def labels_of(frame) -> np.ndarray:
    labels = np.zeros((frame.height, frame.width), np.uint8)
    for obj_id, m in frame.masks:
        labels[m] = obj_id
    return labels


def test_predict_frame_draws_the_poses(tmp_path, dataset, weights, estimator, capsys):
    frame = dataset[0]
    Image.fromarray(labels_of(frame)).save(tmp_path / "labels.png")
    cam = camera_json(tmp_path / "camera.json", frame.K, frame.depth_scale)
    out = tmp_path / "overlay.png"
    poses = load("predict_frame").main([
        "--weights", str(weights), "--rgb", str(frame.rgb_path), "--depth", str(frame.depth_path),
        "--camera", str(cam), "--masks", str(tmp_path / "labels.png"), "--out", str(out),
    ])
    # The label image the example read (visible masks overlap by a few pixels, so a label map
    # is not the same input as frame.masks).
    ref = estimator.estimate(frame.rgb, frame.depth_raw, frame.K, labels_of(frame), depth_scale=frame.depth_scale)
    assert [o.obj_id for o in poses.objects] == [o.obj_id for o in ref.objects]
    for a, b in zip(poses.objects, ref.objects):
        np.testing.assert_allclose(a.t, b.t, atol=1e-9)
    printed = capsys.readouterr().out
    assert f"{len(ref)} objects" in printed and ref.objects[0].name in printed
    drawn = np.asarray(Image.open(out))
    assert drawn.shape == frame.rgb.shape
    # The overlay changed the pixels where the model points project (at least some).
    assert (drawn != frame.rgb).any(axis=2).sum() > 50


def test_score_results_prints_the_report(tmp_path, dataset, capsys):
    path = tmp_path / "gt.csv"
    cfpose.write_results(path, dataset.gt_as_results())
    report = load("score_results").main(["--dataset", str(dataset.root), "--results", str(path), "--out", str(tmp_path / "eval")])
    assert report["overall"]["ad_auc"] == pytest.approx(100.0)
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1].startswith("ALL") and "100.00" in lines[-1]
    assert (tmp_path / "eval" / "report.json").is_file()


def image_msg(arr: np.ndarray, encoding: str, pad: int = 0):
    """A sensor_msgs/Image-like message with `pad` bytes at the end of every row."""
    h, w = arr.shape[:2]
    raw = np.ascontiguousarray(arr).view(np.uint8).reshape(h, -1)
    step = raw.shape[1] + pad
    data = np.zeros((h, step), np.uint8)
    data[:, : raw.shape[1]] = raw
    return types.SimpleNamespace(height=h, width=w, encoding=encoding, step=step, data=data.tobytes(), is_bigendian=0)


def test_ros_callback_turns_messages_into_poses(dataset, estimator):
    ros = load("ros_callback")
    frame = dataset[1]
    rgb, raw, K = frame.rgb, frame.depth_raw, frame.K
    bgr = rgb[..., ::-1]
    np.testing.assert_array_equal(ros.image_to_array(image_msg(bgr, "bgr8", pad=3)), rgb)
    np.testing.assert_array_equal(ros.image_to_array(image_msg(raw, "16UC1", pad=2)), raw)
    with pytest.raises(ValueError, match="encoding"):
        ros.image_to_array(image_msg(rgb, "yuv422"))
    info = types.SimpleNamespace(k=K.ravel().tolist())
    cb = ros.PoseCallback(estimator, depth_scale_mm=frame.depth_scale)
    out = cb(image_msg(bgr, "bgr8"), image_msg(raw, "16UC1"), info, image_msg(labels_of(frame), "mono8"))
    ref = estimator.estimate(rgb, raw, K, labels_of(frame), depth_scale=frame.depth_scale)
    assert [p.obj_id for p in out] == [o.obj_id for o in ref.objects]
    for p, o in zip(out, ref.objects):
        np.testing.assert_allclose(p.position, o.t, atol=1e-12)
        w, x, y, z = o.quaternion_wxyz
        np.testing.assert_allclose(p.orientation_xyzw, (x, y, z, w), atol=1e-12)
    # Float metres (32FC1) give the same poses.
    metres = (raw.astype(np.float64) * (frame.depth_scale / 1000)).astype(np.float32)
    out_m = cb(image_msg(bgr, "bgr8"), image_msg(metres, "32FC1"), info, image_msg(labels_of(frame), "mono8"))
    for a, b in zip(out, out_m):
        np.testing.assert_allclose(a.position, b.position, atol=1e-6)
