"""Estimator.estimate: poses equal to `cfpose predict` on the same frame, every mask form,
and the errors bad arrays and files raise."""

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import cfpose
from conftest import camera_json, run_cli

# Same code, same inputs: the CLI's poses.json and the package agree to float rounding.
POSE_ATOL = 1e-6


def frame_arrays(frame):
    return frame.rgb, frame.depth_raw, frame.K, frame.depth_scale


def label_map(frame) -> np.ndarray:
    labels = np.zeros((frame.height, frame.width), np.uint8)
    for obj_id, m in frame.masks:
        labels[m] = obj_id
    return labels


def assert_same_objects(cli_objects, py_objects):
    assert [o["obj_id"] for o in cli_objects] == [o["obj_id"] for o in py_objects]
    for c, p in zip(cli_objects, py_objects):
        assert c["name"] == p["name"]
        assert c["refine_iterations"] == p["refine_iterations"]
        for key in ("R", "t_m", "quaternion_wxyz"):
            np.testing.assert_allclose(p[key], c[key], atol=POSE_ATOL, err_msg=key)
            np.testing.assert_allclose(
                p["unrefined"][key], c["unrefined"][key], atol=POSE_ATOL, err_msg=key
            )
        assert p["confidence"] == pytest.approx(c["confidence"], abs=1e-6)


def test_poses_equal_cli_predict_on_a_frame_read_with_pillow(
    tmp_path, cfpose_bin, dataset, weights, estimator
):
    frame = dataset[0]
    labels = label_map(frame)
    Image.fromarray(labels).save(tmp_path / "labels.png")
    cam = camera_json(tmp_path / "camera.json", frame.K, frame.depth_scale)
    run_cli(
        cfpose_bin, "predict", "--weights", weights, "--rgb", frame.rgb_path,
        "--depth", frame.depth_path, "--camera", cam, "--masks", tmp_path / "labels.png",
        "--no-overlay", "--out", tmp_path / "out",
    )
    cli = json.loads((tmp_path / "out" / "poses.json").read_text())["frames"][0]

    # The same files through Pillow and NumPy.
    rgb = np.asarray(Image.open(frame.rgb_path).convert("RGB"))
    depth = np.asarray(Image.open(frame.depth_path)).astype(np.uint16)
    labels_back = np.asarray(Image.open(tmp_path / "labels.png"))
    out = estimator.estimate(rgb, depth, frame.K, labels_back, depth_scale=frame.depth_scale)
    py = out.to_dict()
    assert len(out) == len(cli["objects"]) == 3
    assert_same_objects(cli["objects"], py["objects"])
    assert py["lost"] == cli["lost"] == []
    # The typed view agrees with the record.
    for obj, rec in zip(out.objects, py["objects"]):
        np.testing.assert_array_equal(obj.R, rec["R"])
        np.testing.assert_array_equal(obj.t, rec["t_m"])
        assert obj.R.shape == (3, 3) and obj.t.shape == (3,)
        assert abs(np.linalg.det(obj.R) - 1) < 1e-9
        assert 0 < obj.confidence < 1
    t = out.timings_ms
    assert t["segmentation"] is None and t["estimator"] > 0 and t["total"] >= t["estimator"]


def test_poses_equal_cli_predict_on_a_dataset_with_gt_masks(tmp_path, cfpose_bin, dataset, weights, estimator):
    run_cli(
        cfpose_bin, "predict", "--weights", weights, "--frames", dataset.root, "--split", "test",
        "--masks", "gt", "--no-overlay", "--out", tmp_path / "out",
    )
    cli = json.loads((tmp_path / "out" / "poses.json").read_text())["frames"]
    assert len(cli) == len(dataset) == 2
    for frame, cli_frame in zip(dataset, cli):
        rgb, depth, K, scale = frame_arrays(frame)
        out = estimator.estimate(rgb, depth, K, frame.masks, depth_scale=scale)
        assert (cli_frame["scene_id"], cli_frame["im_id"]) == (frame.scene_id, frame.im_id)
        assert_same_objects(cli_frame["objects"], out.to_dict()["objects"])


def test_every_mask_form_gives_the_same_poses(dataset, estimator):
    frame = dataset[1]
    rgb, depth, K, scale = frame_arrays(frame)
    pairs = frame.masks
    ref = estimator.estimate(rgb, depth, K, pairs, depth_scale=scale).to_dict()["objects"]
    as_dict = estimator.estimate(rgb, depth, K, dict(pairs), depth_scale=scale)
    as_dicts = estimator.estimate(
        rgb, depth, K, [{"obj_id": i, "mask": m} for i, m in pairs], depth_scale=scale
    )
    # float32 metres: the conversion `depth_scale` does, done by the caller.
    depth_m = (depth.astype(np.float64) * (scale / 1000.0)).astype(np.float32)
    as_metres = estimator.estimate(rgb, depth_m, K, pairs)
    for other in (as_dict, as_dicts, as_metres):
        assert_same_objects(ref, other.to_dict()["objects"])
    # Non-contiguous inputs are read in logical order.
    flipped = estimator.estimate(
        np.ascontiguousarray(rgb[:, ::-1])[:, ::-1], depth, K, pairs, depth_scale=scale
    )
    assert_same_objects(ref, flipped.to_dict()["objects"])


def test_an_object_without_usable_pixels_is_lost_and_the_others_kept(dataset, estimator):
    frame = dataset[0]
    rgb, depth, K, scale = frame_arrays(frame)
    pairs = frame.masks
    tiny = np.zeros_like(pairs[0][1])
    tiny[0, 0] = True
    out = estimator.estimate(rgb, depth, K, [(pairs[0][0], tiny)] + pairs[1:], depth_scale=scale)
    assert [o.obj_id for o in out.objects] == [i for i, _ in pairs[1:]]
    assert len(out.lost) == 1 and out.lost[0].obj_id == pairs[0][0]
    assert "pixels" in out.lost[0].reason


def test_objects_restricts_the_estimate(weights, dataset):
    frame = dataset[0]
    rgb, depth, K, scale = frame_arrays(frame)
    keep = frame.masks[1][0]
    est = cfpose.Estimator(weights, objects=[keep], refine=0)
    out = est.estimate(rgb, depth, K, frame.masks, depth_scale=scale)
    assert [o.obj_id for o in out.objects] == [keep]
    assert out.objects[0].refine_iterations == 0
    np.testing.assert_array_equal(out.objects[0].R, out.objects[0].unrefined.R)
    with pytest.raises(cfpose.InvalidError, match="object id 99"):
        cfpose.Estimator(weights, objects=[99])


@pytest.mark.parametrize(
    "change, exc, message",
    [
        (lambda a: {**a, "rgb": a["rgb"].astype(np.float32)}, TypeError, "rgb: expected dtype uint8"),
        (lambda a: {**a, "rgb": a["rgb"][..., :2]}, ValueError, r"rgb: expected shape \(H, W, 3\)"),
        (lambda a: {**a, "rgb": a["rgb"].tolist()}, TypeError, "rgb: expected a numpy.ndarray"),
        (lambda a: {**a, "depth": a["depth"].astype(np.int32)}, TypeError, "depth: expected dtype uint16"),
        (lambda a: {**a, "depth": a["depth"][1:]}, ValueError, r"depth: expected shape \(240, 320\)"),
        (lambda a: {**a, "K": np.eye(4)}, ValueError, r"K: expected shape \(3, 3\)"),
        (lambda a: {**a, "K": "K"}, (TypeError, ValueError), "K: "),
        (lambda a: {**a, "masks": a["masks"].astype(np.float32)}, TypeError, "integer dtype"),
        (lambda a: {**a, "masks": a["masks"] > 0}, ValueError, "needs its object id"),
        (lambda a: {**a, "masks": a["masks"][:10]}, ValueError, r"masks: expected shape \(240, 320\)"),
        (lambda a: {**a, "masks": [(1, np.zeros((2, 2), bool))]}, ValueError, r"masks\[0\]\[1\]"),
        (lambda a: {**a, "masks": [(1, a["masks"])]}, TypeError, "boolean mask"),
        (lambda a: {**a, "masks": 7}, TypeError, "masks: expected None"),
        (lambda a: {**a, "depth_scale": -1.0}, ValueError, "depth_scale"),
        # Millimetre depth read as metres: every reading beyond 20 m.
        (lambda a: {**a, "depth_scale": 1000.0}, cfpose.InvalidError, "depth scale is probably wrong"),
        (lambda a: {**a, "depth": a["depth"].astype(np.float32), "depth_scale": 0.1}, ValueError,
         "uint16 depth only"),
    ],
)
def test_bad_arrays_raise_what_was_expected(dataset, estimator, change, exc, message):
    frame = dataset[0]
    good = {
        "rgb": frame.rgb,
        "depth": frame.depth_raw,
        "K": frame.K,
        "masks": label_map(frame),
        "depth_scale": frame.depth_scale,
    }
    a = change(good)
    with pytest.raises(exc, match=message):
        estimator.estimate(a["rgb"], a["depth"], a["K"], a["masks"], depth_scale=a["depth_scale"])


def test_a_mask_of_an_unknown_object_names_it(dataset, estimator):
    frame = dataset[0]
    rgb, depth, K, scale = frame_arrays(frame)
    m = frame.masks[0][1]
    with pytest.raises(cfpose.InvalidError, match="object id 42 is not one these weights know"):
        estimator.estimate(rgb, depth, K, [(42, m)], depth_scale=scale)


def test_no_masks_without_a_segmenter_says_so(dataset, estimator):
    frame = dataset[0]
    assert not estimator.has_segmenter
    with pytest.raises(cfpose.InvalidError, match="no segmentation weights"):
        estimator.estimate(frame.rgb, frame.depth_raw, frame.K, depth_scale=frame.depth_scale)


def test_missing_and_corrupt_weights_name_the_file(tmp_path, weights):
    with pytest.raises(cfpose.MissingFileError) as e:
        cfpose.Estimator(tmp_path / "nowhere")
    assert isinstance(e.value, FileNotFoundError) and isinstance(e.value, cfpose.Error)
    assert "nowhere" in str(e.value)
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in Path(weights).iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    card = (bad / "model.toml").read_text()
    (bad / "model.toml").write_text(card.replace("num_points = ", "num_points = -", 1))
    with pytest.raises(cfpose.InvalidError) as e:
        cfpose.Estimator(bad)
    assert isinstance(e.value, ValueError)
    assert "model.toml" in str(e.value) and "num_points" in str(e.value)
    with pytest.raises(cfpose.InvalidError, match="device"):
        cfpose.Estimator(weights, device="tpu")


def test_estimate_releases_the_gil(dataset, estimator):
    frame = dataset[0]
    rgb, depth, K, scale = frame_arrays(frame)
    masks = frame.masks
    ticks = 0
    stop = threading.Event()

    def count():
        nonlocal ticks
        while not stop.is_set():
            ticks += 1
            time.sleep(0.0005)

    # One warm-up call, then time a few while another thread runs Python code.
    estimator.estimate(rgb, depth, K, masks, depth_scale=scale)
    t = threading.Thread(target=count)
    t.start()
    try:
        before = ticks
        started = time.perf_counter()
        for _ in range(3):
            estimator.estimate(rgb, depth, K, masks, depth_scale=scale)
        elapsed = time.perf_counter() - started
        during = ticks - before
    finally:
        stop.set()
        t.join()
    # With the GIL held the counter would stall for the whole call (at most a switch or two).
    assert elapsed > 0.01
    assert during > 10, f"{during} ticks in {elapsed:.3f} s"


@pytest.mark.slow
def test_segmenter_and_boxes_equal_cli_predict(tmp_path, cfpose_bin, dataset, weights):
    seg = tmp_path / "seg"
    run_cli(
        cfpose_bin, "train-seg", "--dataset", dataset.root, "--train-split", "test",
        "--val-split", "test", "--epochs", "1", "--out", seg,
    )
    est = cfpose.Estimator(weights, seg=seg)
    assert est.has_segmenter
    frame = dataset[0]
    cam = camera_json(tmp_path / "camera.json", frame.K, frame.depth_scale)
    boxes = [{"obj_id": g.obj_id, "bbox": list(g.bbox_visib)} for g in frame.gt]
    (tmp_path / "boxes.json").write_text(json.dumps(boxes))
    found = {}
    for label, cli_masks, py_masks in (("seg", "seg", None), ("boxes", tmp_path / "boxes.json", boxes)):
        out_dir = tmp_path / label
        run_cli(
            cfpose_bin, "predict", "--weights", weights, "--seg", seg, "--rgb", frame.rgb_path,
            "--depth", frame.depth_path, "--camera", cam, "--masks", cli_masks, "--no-overlay",
            "--out", out_dir,
        )
        cli = json.loads((out_dir / "poses.json").read_text())["frames"][0]
        out = est.estimate(frame.rgb, frame.depth_raw, frame.K, py_masks, depth_scale=frame.depth_scale)
        assert_same_objects(cli["objects"], out.to_dict()["objects"])
        assert out.timings_ms["segmentation"] > 0
        found[label] = len(out)
    # One box per object: each gets a mask (the box's pixels with depth at worst).
    assert found["boxes"] == len(boxes)
    # Every component as an instance, as `predict --every-component` gives them; never fewer
    # than one per object.
    out_dir = tmp_path / "every"
    run_cli(
        cfpose_bin, "predict", "--weights", weights, "--seg", seg, "--rgb", frame.rgb_path,
        "--depth", frame.depth_path, "--camera", cam, "--every-component", "--no-overlay",
        "--out", out_dir,
    )
    cli = json.loads((out_dir / "poses.json").read_text())["frames"][0]
    every = cfpose.Estimator(weights, seg=seg, every_component=True).estimate(
        frame.rgb, frame.depth_raw, frame.K, None, depth_scale=frame.depth_scale
    )
    assert_same_objects(cli["objects"], every.to_dict()["objects"])
    assert len(every) >= found["seg"]


def test_icp_runs_when_asked_and_says_what_it_did(weights, dataset):
    frame = dataset[0]
    rgb, depth, K, scale = frame_arrays(frame)
    plain = cfpose.Estimator(weights).estimate(rgb, depth, K, frame.masks, depth_scale=scale)
    assert all(o.icp_accepted is None for o in plain.objects)
    assert plain.timings_ms["icp"] is None
    fitted = cfpose.Estimator(weights, icp=True).estimate(
        rgb, depth, K, frame.masks, depth_scale=scale
    )
    assert [o.obj_id for o in fitted.objects] == [o.obj_id for o in plain.objects]
    assert all(o.icp_accepted in (True, False) for o in fitted.objects)
    assert fitted.timings_ms["icp"] > 0
    for a, b in zip(plain.objects, fitted.objects):
        if not b.icp_accepted:
            # A refused fit keeps the networks' pose.
            np.testing.assert_array_equal(a.R, b.R)
            np.testing.assert_array_equal(a.t, b.t)


def test_turns_run_when_asked_and_say_what_they_did(weights, dataset):
    frame = dataset[0]
    rgb, depth, K, scale = frame_arrays(frame)
    plain = cfpose.Estimator(weights, icp=True).estimate(
        rgb, depth, K, frame.masks, depth_scale=scale
    )
    assert all(o.turned is None for o in plain.objects)
    # The ICP measures each fit; it is finite, and the turns never fit worse than the ICP.
    assert all(o.fit is not None and np.isfinite(o.fit) for o in plain.objects)
    tried = cfpose.Estimator(weights, turns=True).estimate(
        rgb, depth, K, frame.masks, depth_scale=scale
    )
    assert [o.obj_id for o in tried.objects] == [o.obj_id for o in plain.objects]
    assert all(o.turned in (True, False) for o in tried.objects)
    for a, b in zip(plain.objects, tried.objects):
        d = b.to_dict()
        assert d["turned"] == b.turned
        assert d["fit"] == b.fit
        assert b.fit >= a.fit - 1e-9
        if not b.turned:
            # Kept: the ICP's pose, as without the turns.
            np.testing.assert_allclose(a.R, b.R, atol=1e-12)
            np.testing.assert_allclose(a.t, b.t, atol=1e-12)
