"""Datasets as arrays with their GT, and NumPy round trips of frames, poses and results."""

import hashlib
import json
import math

import numpy as np
import pytest
from PIL import Image

import cfpose
from conftest import SIZE, run_cli


def test_frames_iterate_as_arrays_with_their_gt(synth_root, dataset):
    assert (dataset.format, dataset.split, len(dataset)) == ("bop", "test", 2)
    assert sorted(dataset.objects) == list(range(1, 10))
    gt_file = json.loads((synth_root / "test" / "000000" / "scene_gt.json").read_text())
    cam_file = json.loads((synth_root / "test" / "000000" / "scene_camera.json").read_text())
    frames = list(dataset)
    assert [(f.scene_id, f.im_id) for f in frames] == [(0, 0), (0, 1)]
    for f in frames:
        w, h = SIZE
        assert (f.width, f.height) == SIZE
        rgb, depth, raw = f.rgb, f.depth, f.depth_raw
        assert rgb.dtype == np.uint8 and rgb.shape == (h, w, 3)
        assert depth.dtype == np.float32 and depth.shape == (h, w)
        assert raw.dtype == np.uint16
        # Metres = raw x depth_scale (mm per unit) / 1000.
        np.testing.assert_allclose(depth, raw * f.depth_scale / 1000.0, rtol=1e-6)
        # The PNG itself, read with Pillow, is the same array.
        np.testing.assert_array_equal(rgb, np.asarray(Image.open(f.rgb_path).convert("RGB")))
        cam = cam_file[str(f.im_id)]
        np.testing.assert_allclose(f.K.ravel(), cam["cam_K"])
        assert f.depth_scale == cam["depth_scale"]
        gts = gt_file[str(f.im_id)]
        assert [g.obj_id for g in f.gt] == [g["obj_id"] for g in gts]
        for g, ref in zip(f.gt, gts):
            np.testing.assert_allclose(g.R.ravel(), ref["cam_R_m2c"], atol=1e-12)
            np.testing.assert_allclose(g.t * 1000.0, ref["cam_t_m2c"], atol=1e-9)  # mm on disk
        masks = f.masks
        assert [i for i, _ in masks] == [g.obj_id for g in f.gt]
        for (_, m), g in zip(masks, f.gt):
            assert m.dtype == bool and m.shape == (h, w) and m.any()
            x, y, bw, bh = g.bbox_visib
            ys, xs = np.nonzero(m)
            # bop_toolkit's calc_2d_bbox: width = x_max - x_min.
            assert (xs.min(), ys.min(), xs.max() - xs.min(), ys.max() - ys.min()) == (x, y, bw, bh)
    assert dataset[-1].im_id == 1
    with pytest.raises(IndexError, match="out of range"):
        dataset[2]
    with pytest.raises(IndexError, match="scene_id 5"):
        dataset.frame(5, 0)
    assert len(dataset.targets) == sum(len(f.gt) for f in frames)


def test_shared_lmo_sample_opens_without_depth(shared_data):
    ds = cfpose.Dataset(shared_data / "lmo_bop_sample", format="bop")
    assert len(ds) > 0
    f = ds[0]
    assert f.depth is None and f.depth_raw is None
    assert f.rgb.shape == (f.height, f.width, 3)
    o = ds.objects[f.gt[0].obj_id]
    pts = o.model_points()
    assert pts.shape[1] == 3 and pts.shape[0] > 100
    # In metres: no side of the box exceeds the stated diameter, its diagonal is no shorter.
    extent = pts.max(0) - pts.min(0)
    assert extent.max() <= 1.001 * o.diameter_m <= 1.002 * np.linalg.norm(extent)
    assert o.symmetries()[0] == cfpose.Pose(np.eye(3), np.zeros(3))


def test_dataset_errors_name_the_folder(tmp_path, synth_root):
    with pytest.raises(cfpose.Error, match="nowhere"):
        cfpose.Dataset(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="format"):
        cfpose.Dataset(synth_root, format="coco")
    info = synth_root / "models" / "models_info.json"
    copy = tmp_path / "copy"
    copy.mkdir()
    (copy / "models").mkdir()
    (copy / "models" / "models_info.json").write_text(info.read_text().replace('"diameter"', '"diam"', 1))
    (copy / "test").symlink_to(synth_root / "test")
    with pytest.raises(cfpose.InvalidError) as e:
        cfpose.Dataset(copy, format="bop")
    assert "models_info.json" in str(e.value) and "diameter" in str(e.value)


def test_pose_round_trips_through_numpy():
    rng = np.random.default_rng(1)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    q *= np.sign(q[0])
    p = cfpose.Pose.from_quaternion(q, [0.1, -0.2, 0.7])
    np.testing.assert_allclose(p.quaternion_wxyz, q, atol=1e-12)
    np.testing.assert_allclose(p.R @ p.R.T, np.eye(3), atol=1e-12)
    again = cfpose.Pose(p.R, p.t)
    assert again == p
    m = p.matrix
    assert m.shape == (4, 4)
    np.testing.assert_array_equal(m[:3, :3], p.R)
    assert cfpose.Pose.from_matrix(m) == p
    pts = rng.normal(size=(5, 3))
    np.testing.assert_allclose(p.transform(pts), pts @ p.R.T + p.t, atol=1e-12)
    np.testing.assert_allclose(p.inverse().transform(p.transform(pts)), pts, atol=1e-12)
    np.testing.assert_allclose(p.compose(p.inverse()).matrix, np.eye(4), atol=1e-12)


def test_results_round_trip_through_a_bop19_csv(tmp_path, dataset):
    results = dataset.gt_as_results()
    path = tmp_path / "r.csv"
    cfpose.write_results(path, results)
    header = path.read_text().splitlines()[0]
    assert header == "scene_id,im_id,obj_id,score,R,t,time"
    back = cfpose.read_results(path)
    assert len(back) == len(results)
    for a, b in zip(results, back):
        assert (a["scene_id"], a["im_id"], a["obj_id"]) == (b["scene_id"], b["im_id"], b["obj_id"])
        np.testing.assert_allclose(b["R"], a["R"], atol=1e-6)
        np.testing.assert_allclose(b["t"], a["t"], atol=1e-6)
    with pytest.raises(ValueError, match=r"results\[0\]\[\"R\"\]"):
        cfpose.write_results(path, [{**results[0], "R": 2 * np.eye(3)}])
    with pytest.raises(TypeError, match="list of dicts"):
        cfpose.write_results(path, "not a list")


def sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_synth_writes_what_the_cli_writes(tmp_path, cfpose_bin):
    run_cli(
        cfpose_bin, "synth", "--out", tmp_path / "cli", "--split", "train", "--scenes", "1",
        "--frames", "1", "--seed", "9", "--size", "160x120", "--objects-per-frame", "2",
    )
    s = cfpose.synth(tmp_path / "py", split="train", scenes=1, frames=1, seed=9, size=(160, 120), objects_per_frame=(2, 2))
    assert s["frames"] == 1 and s["instances"] == 2
    for rel in ("train/000000/rgb/000000.png", "train/000000/depth/000000.png", "train/000000/scene_gt.json"):
        assert sha(tmp_path / "py" / rel) == sha(tmp_path / "cli" / rel), rel
    with pytest.raises(cfpose.InvalidError, match="not empty|exists|already"):
        cfpose.synth(tmp_path / "py", scenes=1, frames=1, size=(160, 120))
    with pytest.raises(ValueError, match="camera"):
        cfpose.synth(tmp_path / "x", camera="fisheye")


def test_ycbv_sample_frames_and_poses_equal_cli_predict(tmp_path, shared_data, cfpose_bin):
    root = shared_data / "ycbv_sample"
    ds = cfpose.Dataset(root)
    assert ds.format == "ycbv" and len(ds) == 2
    f = ds[1]
    raw, depth = f.depth_raw, f.depth
    # factor_depth 10000: 0.1 mm per raw unit.
    assert f.depth_scale == pytest.approx(0.1)
    np.testing.assert_allclose(depth, raw * 1e-4, rtol=1e-6)
    labels = np.asarray(Image.open(root / "data" / "000002-label.png"))
    assert [g.obj_id for g in f.gt] == [1, 3, 9, 11]
    for (obj_id, m), g in zip(f.masks, f.gt):
        assert obj_id == g.obj_id
        np.testing.assert_array_equal(m, labels == obj_id)
    # Untrained weights for the 21 classes; the CLI and the package on the real frames.
    weights = cfpose.init_weights(tmp_path / "w", dataset=ds)
    run_cli(cfpose_bin, "predict", "--weights", weights, "--frames", root, "--masks", "gt",
            "--no-overlay", "--out", tmp_path / "out")
    cli = json.loads((tmp_path / "out" / "poses.json").read_text())["frames"]
    est = cfpose.Estimator(weights)
    for frame, c in zip(ds, cli):
        out = est.estimate(frame.rgb, frame.depth_raw, frame.K, frame.masks, depth_scale=frame.depth_scale)
        py = out.to_dict()["objects"]
        assert [o["obj_id"] for o in py] == [o["obj_id"] for o in c["objects"]] and py
        for a, b in zip(py, c["objects"]):
            np.testing.assert_allclose(a["t_m"], b["t_m"], atol=1e-6)
            np.testing.assert_allclose(a["R"], b["R"], atol=1e-6)
