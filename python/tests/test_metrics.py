"""Metrics on arrays (hand-computed cases), equal to `cfpose eval`'s per-instance records and
its report.json."""

import csv
import json
import math

import numpy as np
import pytest

import cfpose
from conftest import run_cli

I3 = np.eye(3)


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


SQUARE = np.array([[0.1, 0.1, 0], [-0.1, 0.1, 0], [-0.1, -0.1, 0], [0.1, -0.1, 0]])


def test_add_adi_hand_computed():
    t = np.zeros(3)
    # A pure translation moves every point by its length.
    assert cfpose.add(I3, [0.03, 0.04, 0], I3, t, SQUARE) == pytest.approx(0.05)
    # A quarter turn maps each corner of the square onto the next, one side (0.2 m) away:
    # ADD sees the side, ADD-S (nearest point) sees nothing.
    assert cfpose.add(rot_z(math.pi / 2), t, I3, t, SQUARE) == pytest.approx(0.2)
    assert cfpose.adi(rot_z(math.pi / 2), t, I3, t, SQUARE) == pytest.approx(0.0, abs=1e-12)
    # Directions differ for an estimate that collapses onto one GT point.
    pts = np.array([[0, 0, 0], [1.0, 0, 0]])
    assert cfpose.adi(I3, [0.5, 0, 0], I3, t, pts, "gt_to_est") == pytest.approx(0.5)
    assert cfpose.adi(I3, [0.5, 0, 0], I3, t, pts, direction="est_to_gt") == pytest.approx(0.5)
    with pytest.raises(ValueError, match="direction"):
        cfpose.adi(I3, t, I3, t, pts, "both")


def test_mssd_mspd_re_te_hand_computed():
    t = np.zeros(3)
    # MSSD: the largest point distance, minimised over the symmetries.
    assert cfpose.mssd(rot_z(math.pi / 2), t, I3, t, SQUARE) == pytest.approx(0.2)
    quarter = cfpose.Pose(rot_z(math.pi / 2), t)
    assert cfpose.mssd(rot_z(math.pi / 2), t, I3, t, SQUARE, [cfpose.Pose(I3, t), quarter]) == pytest.approx(0, abs=1e-12)
    assert cfpose.mssd(rot_z(math.pi / 2), t, I3, t, SQUARE, [{"R": rot_z(math.pi / 2), "t": t}]) == pytest.approx(0, abs=1e-12)
    # MSPD: 1 cm at 1 m with f = 100 px is 1 px.
    K = np.array([[100.0, 0, 50], [0, 100, 50], [0, 0, 1]])
    at_1m = np.array([0, 0, 1.0])
    assert cfpose.mspd(I3, at_1m + [0.01, 0, 0], I3, at_1m, K, SQUARE) == pytest.approx(1.0)
    assert cfpose.re(rot_z(0.3), I3) == pytest.approx(0.3)
    assert cfpose.te([1, 2, 2], [0, 0, 0]) == pytest.approx(3.0)


def test_vocap_auc_hand_computed():
    assert cfpose.vocap_auc([0.0, 0.0]) == pytest.approx(1.0)
    # The right-endpoint sum: (0, 2 cm] at accuracy 1/2, the rest up to 10 cm at 1.
    assert cfpose.vocap_auc([0.02, 0.06]) == pytest.approx((0.02 * 0.5 + 0.08) / 0.1)
    # Half the instances at 0, half missed.
    assert cfpose.vocap_auc([0.0, math.inf]) == pytest.approx(0.5)
    assert cfpose.vocap_auc(np.array([0.2, 0.3])) == 0.0
    assert math.isnan(cfpose.vocap_auc([]))


@pytest.mark.parametrize(
    "call, exc, message",
    [
        (lambda: cfpose.add(np.eye(2), np.zeros(3), I3, np.zeros(3), SQUARE), ValueError, r"R_est: expected shape \(3, 3\)"),
        (lambda: cfpose.add(I3, np.zeros(4), I3, np.zeros(3), SQUARE), ValueError, r"t_est: expected shape \(3,\)"),
        (lambda: cfpose.add(I3, np.zeros(3), I3, np.zeros(3), SQUARE[:, :2]), ValueError, r"pts: expected shape \(N, 3\)"),
        (lambda: cfpose.add(I3, [0, 0, np.nan], I3, np.zeros(3), SQUARE), ValueError, "finite"),
        (lambda: cfpose.add(I3, np.zeros(3), I3, np.zeros(3), np.zeros((0, 3))), ValueError, "no points"),
        (lambda: cfpose.mssd(I3, np.zeros(3), I3, np.zeros(3), SQUARE, [{"R": I3}]), ValueError, r"syms\[0\]"),
        (lambda: cfpose.Pose(2 * I3, np.zeros(3)), ValueError, "R: "),
    ],
)
def test_bad_metric_inputs_say_what_was_expected(call, exc, message):
    with pytest.raises(exc, match=message):
        call()


def perturbed_results(dataset, rng):
    """The GT moved by up to 2 cm and turned by up to 0.1 rad: finite, varied errors."""
    out = []
    for r in dataset.gt_as_results():
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        a = rng.uniform(0, 0.1)
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        turn = np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K
        out.append({**r, "R": turn @ r["R"], "t": r["t"] + rng.uniform(-0.02, 0.02, 3), "score": rng.uniform()})
    return out


def test_metrics_and_report_equal_cfpose_eval(tmp_path, cfpose_bin, dataset):
    results = perturbed_results(dataset, np.random.default_rng(0))
    csv_path = tmp_path / "results.csv"
    cfpose.write_results(csv_path, results)
    run_cli(cfpose_bin, "eval", "--dataset", dataset.root, "--results", csv_path, "--out", tmp_path / "eval")
    cli_report = json.loads((tmp_path / "eval" / "report.json").read_text())
    with open(tmp_path / "eval" / "records.csv") as f:
        records = list(csv.DictReader(f))
    assert len(records) == len(results) > 0

    # Per instance: the package's metrics on the same (CSV-rounded) poses.
    read = {(r["scene_id"], r["im_id"], r["obj_id"]): r for r in cfpose.read_results(csv_path)}
    objects = dataset.objects
    points = {i: o.model_points() for i, o in objects.items()}
    syms = {i: o.symmetries() for i, o in objects.items()}
    for rec in records:
        key = (int(rec["scene_id"]), int(rec["im_id"]), int(rec["obj_id"]))
        frame = dataset.frame(key[0], key[1])
        gt = frame.gt[int(rec["gt_index"])]
        est = read[key]
        pts = points[key[2]]
        args = (est["R"], est["t"], gt.R, gt.t)
        assert cfpose.add(*args, pts) == pytest.approx(float(rec["add_m"]), rel=1e-12)
        assert cfpose.adi(*args, pts) == pytest.approx(float(rec["adi_m"]), rel=1e-12)
        assert cfpose.mssd(*args, pts, syms[key[2]]) == pytest.approx(float(rec["mssd_m"]), rel=1e-12)
        mspd = cfpose.mspd(*args, frame.K, pts, syms[key[2]]) * 640 / frame.width
        assert mspd == pytest.approx(float(rec["mspd_px"]), rel=1e-12)

    # The pooled AUC from the per-instance ADD-S.
    auc = cfpose.vocap_auc([float(r["adi_m"]) for r in records])
    assert auc * 100 == pytest.approx(cli_report["overall"]["adi_auc"], rel=1e-12)

    # evaluate() returns the same report.json, from the path, from the list, with `out`.
    assert cfpose.evaluate(dataset, csv_path) == cli_report
    assert cfpose.evaluate(dataset.root, cfpose.read_results(csv_path)) == cli_report
    again = cfpose.evaluate(dataset, str(csv_path), out=tmp_path / "py-eval")
    assert json.loads((tmp_path / "py-eval" / "report.json").read_text()) == again == cli_report
    # A metric subset and the other ADD-S direction reach the report too.
    sub = cfpose.evaluate(dataset, csv_path, metrics=["add"], adi_direction="est_to_gt")
    assert sub["metrics"] == ["add"] and sub["adi_direction"] == "est_to_gt"
    assert sub["overall"]["adi_auc"] is None


def test_ground_truth_scores_100_like_the_cli_on_shared_data(tmp_path, cfpose_bin, shared_data):
    root = shared_data / "lmo_bop_sample"
    run_cli(cfpose_bin, "eval", "--dataset", root, "--gt-as-results", "--out", tmp_path / "eval")
    cli = json.loads((tmp_path / "eval" / "report.json").read_text())
    py = cfpose.evaluate(root, "gt")
    assert py == cli
    o = py["overall"]
    for key in ("add_auc", "adi_auc", "ad_lt_2cm", "mssd_recall", "mspd_recall"):
        assert o[key] == pytest.approx(100.0), key


def test_evaluate_errors_name_the_file_and_field(tmp_path, dataset):
    with pytest.raises(cfpose.MissingFileError, match="nowhere.csv"):
        cfpose.evaluate(dataset, tmp_path / "nowhere.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("scene_id,im_id,obj_id,score,R,t,time\n0,0,1,1,1 0 0 0 1 0 0 0 1,0 0 x,-1\n")
    with pytest.raises(cfpose.InvalidError) as e:
        cfpose.evaluate(dataset, bad)
    assert "bad.csv" in str(e.value) and "line 2" in str(e.value) and "t" in str(e.value)
    unknown = [{"scene_id": 0, "im_id": 0, "obj_id": 77, "R": I3, "t": [0, 0, 1]}]
    with pytest.raises(cfpose.InvalidError, match="unknown object id 77"):
        cfpose.evaluate(dataset, unknown)
    with pytest.raises(ValueError, match=r'results\[0\]: missing "im_id"'):
        cfpose.evaluate(dataset, [{"scene_id": 0, "obj_id": 1, "R": I3, "t": [0, 0, 1]}])
    with pytest.raises(ValueError, match="metrics"):
        cfpose.evaluate(dataset, "gt", metrics=["nope"])
    with pytest.raises(cfpose.InvalidError, match="no-dataset: not a recognised dataset"):
        cfpose.evaluate(tmp_path / "no-dataset", "gt")
