//! End-to-end trials on the built-in objects (issue 14, "Tests"): ground-truth grasps succeed
//! on a can and a box, a pose 5 cm off fails, a trial repeats bit for bit, and the hand never
//! goes into the table.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::object;

use cfpose_geom::Pose;
use cfpose_sim::grasp::PlannerConfig;
use cfpose_sim::physics::FailureReason;
use cfpose_sim::trial::{
    GroundTruth, InjectedError, Observation, Perception, SimObject, TrialConfig, TrialRecord,
    protocol_placements, run_trial, run_trials, trial_seed,
};
use nalgebra::Vector3;

const SEED: u64 = 7;

/// The true pose shifted 5 cm sideways on the table, across the object's narrowest horizontal
/// extent (along its long side a 5 cm shift may still land on the object, as it would on a
/// real robot).
struct FiveCmOff {
    world_t_cam: Pose,
    vertices: Vec<[f64; 3]>,
}

impl FiveCmOff {
    fn narrowest_horizontal(&self, world_t_obj: &Pose) -> Vector3<f64> {
        let pts: Vec<[f64; 3]> = self
            .vertices
            .iter()
            .map(|p| world_t_obj.transform(p))
            .collect();
        (0..180)
            .map(|deg| {
                let a = f64::from(deg).to_radians();
                let d = Vector3::new(a.cos(), a.sin(), 0.0);
                let (lo, hi) = pts.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| {
                    let x = d.dot(&Vector3::from(*p));
                    (lo.min(x), hi.max(x))
                });
                (hi - lo, d)
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, d)| d)
            .unwrap()
    }
}

impl Perception for FiveCmOff {
    fn name(&self) -> String {
        "gt+5cm_x".into()
    }
    fn needs_frame(&self) -> bool {
        false
    }
    fn estimate(&self, obs: &Observation<'_>) -> cfpose_sim::Result<Option<Pose>> {
        let world = self.world_t_cam.compose(&obs.cam_t_obj_true);
        let dir = self.narrowest_horizontal(&world);
        let off = Pose::new(world.r, world.t + dir * 0.05);
        Ok(Some(self.world_t_cam.inverse().compose(&off)))
    }
}

fn summary(records: &[TrialRecord]) -> String {
    records
        .iter()
        .map(|r| {
            format!(
                "#{} ok={} {:?} lifted={:.3} clear={:.3} slip={:.3} mass={:.3} tilt={:.0}",
                r.trial,
                r.success,
                r.failure,
                r.execution.map_or(f64::NAN, |e| e.lifted_m),
                r.execution.map_or(f64::NAN, |e| e.clearance_m),
                r.execution.map_or(f64::NAN, |e| e.slip_m),
                r.mass_kg,
                r.grasp.map_or(f64::NAN, |g| g.tilt_rad.to_degrees())
            )
        })
        .collect::<Vec<_>>()
        .join("\n")
}

fn gt_trials(name: &str) -> Vec<TrialRecord> {
    let obj = object(name);
    let cfg = TrialConfig::default();
    let placements = protocol_placements(3, 4, cfg.region_half_m, SEED, obj.obj_id);
    run_trials(&obj, &placements, SEED, &cfg, &GroundTruth)
        .unwrap()
        .into_iter()
        .map(|o| o.record)
        .collect()
}

fn assert_gt_grasps_succeed(name: &str) {
    let records = gt_trials(name);
    let ok = records.iter().filter(|r| r.success).count();
    // 12 trials: at most one failure (>= 95 % over the full protocol is the CLI's check).
    assert!(
        ok + 1 >= records.len(),
        "{name}: {ok}/{}\n{}",
        records.len(),
        summary(&records)
    );
    for r in &records {
        assert!(r.settle.at_rest, "{name}: trial {} did not settle", r.trial);
        // At rest on the table: the true pose's lowest vertex is on z = 0 (within the contact
        // tolerance and the hull's rounding).
        if let Some(e) = r.execution {
            assert!(
                e.min_hand_z_m > -0.002,
                "{name}: hand into the table: {e:?}"
            );
        }
    }
}

#[test]
fn gt_pose_grasps_succeed_on_a_can() {
    assert_gt_grasps_succeed("can");
}

#[test]
fn gt_pose_grasps_succeed_on_a_box() {
    assert_gt_grasps_succeed("printed_box");
}

/// Compound collision shapes (the screwdriver's handle and shaft, the bowl's 25 V-HACD parts)
/// come to rest and are held. With rapier's contact clustering on, neither ever came to rest:
/// they still turned at 0.5-3.4 rad/s after the settle, and the screwdriver was pushed off
/// its grasp on the way in.
#[test]
fn compound_objects_come_to_rest_and_ground_truth_grasps_hold_them() {
    for name in ["screwdriver", "bowl"] {
        let obj = object(name);
        assert!(obj.shape.as_compound().is_some(), "{name} is a compound");
        let records = gt_trials(name);
        for r in &records {
            assert!(
                r.settle.at_rest
                    && r.settle.final_speed_m_s < 0.005
                    && r.settle.final_angular_rad_s < 0.05,
                "{name}: trial {} still moving: {:?}",
                r.trial,
                r.settle
            );
        }
        // A bowl upside down (16 cm across, the hand opens 12) leaves no grasp from above;
        // every other resting pose is held, at most one trial aside.
        let reachable: Vec<&TrialRecord> = records
            .iter()
            .filter(|r| r.failure != Some(FailureReason::NoReachableGrasp))
            .collect();
        let ok = reachable.iter().filter(|r| r.success).count();
        assert!(
            reachable.len() >= records.len() / 2 && ok + 1 >= reachable.len(),
            "{name}: {ok}/{} of {}\n{}",
            reachable.len(),
            records.len(),
            summary(&records)
        );
    }
}

#[test]
fn a_pose_5_cm_off_fails() {
    for name in ["can", "printed_box"] {
        let obj = object(name);
        let cfg = TrialConfig::default();
        let placements = protocol_placements(2, 3, cfg.region_half_m, SEED, obj.obj_id);
        let p = FiveCmOff {
            world_t_cam: cfg.camera.world_t_cam(),
            vertices: obj.mesh.vertices_m.clone(),
        };
        let records: Vec<TrialRecord> = run_trials(&obj, &placements, SEED, &cfg, &p)
            .unwrap()
            .into_iter()
            .map(|o| o.record)
            .collect();
        assert!(
            records.iter().all(|r| !r.success),
            "{name}:\n{}",
            summary(&records)
        );
        for r in &records {
            assert!(
                (r.te_m.unwrap() - 0.05).abs() < 1e-9,
                "the estimate is 5 cm off: {:?}",
                r.te_m
            );
            assert!(
                matches!(
                    r.failure,
                    Some(
                        FailureReason::Missed
                            | FailureReason::Collided
                            | FailureReason::NoReachableGrasp
                    )
                ),
                "{:?}",
                r.failure
            );
            if let Some(e) = r.execution {
                assert!(
                    e.min_hand_z_m > -0.002,
                    "{name}: hand into the table: {e:?}"
                );
            }
        }
    }
}

#[test]
fn a_trial_repeats_bit_for_bit() {
    let obj = object("printed_box");
    let cfg = TrialConfig {
        always_render: true,
        ..TrialConfig::default()
    };
    let placements = protocol_placements(1, 2, cfg.region_half_m, SEED, obj.obj_id);
    let perception = InjectedError {
        translation_m: 0.01,
        rotation_rad: 0.1,
    };
    let seed = trial_seed(SEED, obj.obj_id, 1);
    let a = run_trial(&obj, &placements[1], 1, seed, &cfg, &perception).unwrap();
    let b = run_trial(&obj, &placements[1], 1, seed, &cfg, &perception).unwrap();
    let strip = |r: &TrialRecord| TrialRecord {
        timings: Default::default(),
        ..r.clone()
    };
    assert_eq!(strip(&a.record), strip(&b.record));
    let json = |r: &TrialRecord| serde_json::to_string(&strip(r)).unwrap();
    assert_eq!(json(&a.record), json(&b.record));
    let (fa, fb) = (a.frame.unwrap(), b.frame.unwrap());
    assert_eq!(fa.rgb, fb.rgb);
    assert_eq!(fa.depth_m, fb.depth_m);
    // Another seed draws another error direction, so another estimate.
    let c = run_trial(&obj, &placements[1], 1, seed + 1, &cfg, &perception).unwrap();
    assert_ne!(c.record.world_t_obj_est, a.record.world_t_obj_est);
}

#[test]
fn gt_pose_grasps_succeed_on_the_ycb_soup_can() {
    use cfpose_data::model_set::{ModelSetConfig, UnitChoice, build_model_set};
    let Some(ycb) = cfpose_testkit::shared_data("ycb_textured") else {
        return;
    };
    let name = "005_tomato_soup_can";
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("src");
    std::fs::create_dir_all(&src).unwrap();
    std::os::unix::fs::symlink(ycb.join(name), src.join(name)).unwrap();
    // The YCB-Video frame: only this object's line of to_ycbv_frame.txt.
    let all = std::fs::read_to_string(ycb.join("to_ycbv_frame.txt")).unwrap();
    let line: String = all.lines().filter(|l| l.starts_with(name)).collect();
    let transforms = dir.path().join("t.txt");
    std::fs::write(&transforms, line).unwrap();
    let models = dir.path().join("models");
    let cfg = ModelSetConfig {
        source: src,
        transforms: Some(transforms),
        ids: None,
        unit: UnitChoice::Auto,
        symmetric_obj_ids: Some(Vec::new()),
        overwrite: false,
    };
    build_model_set(&cfg, &models).unwrap();
    let o = cfpose_data::synth::load_object_dir(&models, cfpose_data::mesh::LengthUnit::Millimetre)
        .unwrap()
        .remove(0);
    let obj = SimObject::new(
        o.obj_id,
        &o.name,
        o.mesh,
        o.texture,
        false,
        &PlannerConfig::default(),
        None,
    )
    .unwrap();
    let cfg = TrialConfig::default();
    let placements = protocol_placements(2, 2, cfg.region_half_m, SEED, obj.obj_id);
    let records: Vec<TrialRecord> = run_trials(&obj, &placements, SEED, &cfg, &GroundTruth)
        .unwrap()
        .into_iter()
        .map(|o| o.record)
        .collect();
    assert!(records.iter().all(|r| r.success), "{}", summary(&records));
    // The soup can weighs 0.35 kg in reality; at the default 500 kg/m^3 its shape gives
    // about half that (a plausible, not a measured, mass).
    assert!(
        (0.1..0.4).contains(&records[0].mass_kg),
        "{}",
        records[0].mass_kg
    );
}

/// The motors press with the force asked for: the pads' measured normal force over the hold
/// is about the limit (before the fix it was 7.5 N whatever the limit), and physics follows
/// from it. With pad friction 0.9 (rapier averages the
/// pad's 1.2 and the object's 0.6), two pads at 3 N hold at most 5.4 N, less than a 1.5 kg
/// can's 14.7 N weight, so it slips; at 60 N they hold 108 N, so it is lifted.
#[test]
fn the_pads_press_with_the_grip_force_and_a_weak_grip_drops_a_heavy_can() {
    let obj = object("can").with_mass_kg(1.5).unwrap();
    let run = |grip_force_n: f64| -> Vec<TrialRecord> {
        let mut cfg = TrialConfig::default();
        cfg.physics.grip_force_n = grip_force_n;
        let placements = protocol_placements(2, 2, cfg.region_half_m, SEED, obj.obj_id);
        run_trials(&obj, &placements, SEED, &cfg, &GroundTruth)
            .unwrap()
            .into_iter()
            .map(|o| o.record)
            .collect()
    };
    let firm = run(60.0);
    assert!(firm.iter().all(|r| r.success), "{}", summary(&firm));
    for r in &firm {
        let e = r.execution.unwrap();
        assert!(
            // A contact normal off the closing axis presses harder than the motor (a wedge).
            (45.0..90.0).contains(&e.grip_force_n),
            "60 N asked, {:.1} N pressed",
            e.grip_force_n
        );
        assert!(
            e.pad_penetration_m < 0.008,
            "a pad sank {:.1} mm into the can",
            e.pad_penetration_m * 1e3
        );
    }
    let weak = run(3.0);
    assert!(weak.iter().all(|r| !r.success), "{}", summary(&weak));
    assert!(
        weak.iter().all(|r| matches!(
            r.failure,
            Some(FailureReason::Slipped | FailureReason::Missed)
        )),
        "{}",
        summary(&weak)
    );
}
