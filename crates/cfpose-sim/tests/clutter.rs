//! Clutter around the target (issue 14, "one target object plus optional clutter"): the
//! clutter settles on the table clear of the target, the planner keeps the hand off it, and a
//! grasp planned without it runs into it.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;
use common::object;

use cfpose_geom::Pose;
use cfpose_sim::grasp::{Obstacle, choose_grasp, choose_grasp_among, hand_clears};
use cfpose_sim::physics::{FailureReason, SimWorld};
use cfpose_sim::trial::{
    ClutterConfig, GroundTruth, SimObject, TrialConfig, protocol_placements, run_trials_among,
};
use nalgebra::{Matrix3, Vector3};
use rapier3d::prelude::SharedShape;

const SEED: u64 = 11;

fn lowest_z(o: &SimObject, pose: &Pose) -> f64 {
    o.mesh
        .vertices_m
        .iter()
        .map(|v| pose.transform(v)[2])
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn clutter_rests_on_the_table_around_the_target_and_gt_grasps_avoid_it() {
    let pool = vec![
        object("can"),
        object("printed_box"),
        object("brick"),
        object("bottle"),
    ];
    let cfg = TrialConfig {
        clutter: ClutterConfig {
            count: 3,
            ..ClutterConfig::default()
        },
        ..TrialConfig::default()
    };
    let target = &pool[0];
    let placements = protocol_placements(2, 3, cfg.region_half_m, SEED, target.obj_id);
    let records: Vec<_> = run_trials_among(target, &pool, &placements, SEED, &cfg, &GroundTruth)
        .unwrap()
        .into_iter()
        .map(|o| o.record)
        .collect();
    let mut ok = 0;
    for r in &records {
        assert_eq!(r.clutter.len(), 3, "trial {}: {:?}", r.trial, r.clutter);
        for c in &r.clutter {
            assert_ne!(c.obj_id, target.obj_id, "the target is not its own clutter");
            let o = pool.iter().find(|o| o.obj_id == c.obj_id).unwrap();
            let low = lowest_z(o, &c.world_t_obj);
            assert!(
                (-0.004..0.01).contains(&low),
                "trial {}: {} rests with its lowest point at {low} m",
                r.trial,
                c.name
            );
            // Not on top of the target: centres stay apart on the table.
            let d = (c.world_t_obj.t - r.world_t_obj_true.t).xy().norm();
            assert!(
                d > 0.03,
                "trial {}: {} {d} m from the target",
                r.trial,
                c.name
            );
        }
        let e = r
            .execution
            .expect("a GT grasp is reachable around 3 objects");
        assert!(
            !e.hit_clutter,
            "trial {}: the planned hand ran into clutter",
            r.trial
        );
        ok += usize::from(r.success);
    }
    assert!(
        ok + 1 >= records.len(),
        "{ok} of {} GT grasps held",
        records.len()
    );
    // Deterministic: the same seed places and settles the same clutter.
    let again =
        run_trials_among(target, &pool, &placements[..1], SEED, &cfg, &GroundTruth).unwrap();
    assert_eq!(again[0].record.clutter, records[0].clutter);
}

#[test]
fn a_grasp_planned_without_the_clutter_runs_into_it_and_the_planner_avoids_it() {
    let target = object("can");
    let cfg = TrialConfig::default();
    // The can standing upright, so that its top-down grasps close along every direction.
    let upright = Pose::new(Matrix3::identity(), Vector3::zeros());
    let start = Pose::new(
        upright.r,
        Vector3::z() * (0.001 - lowest_z(&target, &upright)),
    );
    let mut world = SimWorld::new(&target.shape, &start, &target.physics(&cfg.physics)).unwrap();
    world.settle();
    let rest = world.object_pose();
    let blind = choose_grasp(&target.grasps, &rest, cfg.max_tilt_rad).unwrap();
    // A slab 2 cm thick, 2.4 cm wide and 8 cm tall, standing where the first open pad comes down: 2 mm outside the
    // pad's inner face along the closing axis, so it overlaps the pad but not the can.
    let g = &target.grasps.planner.gripper;
    let closing = blind.world_t_gripper.r.column(0).into_owned();
    let side = Vector3::new(closing.x, closing.y, 0.0).normalize();
    let (hx, hy, hz) = (0.01, 0.012, 0.04);
    let centre = blind.world_t_gripper.t + side * (blind.half_opening_m + 0.002 + hx);
    let r = Matrix3::from_columns(&[side, Vector3::z().cross(&side), Vector3::z()]);
    let wall_pose = Pose::new(r, Vector3::new(centre.x, centre.y, hz));
    let wall = SharedShape::cuboid(hx as f32, hy as f32, hz as f32);
    let obstacles = [Obstacle {
        shape: wall.clone(),
        world_t_shape: wall_pose,
    }];
    assert!(
        !hand_clears(&blind, g, cfg.physics.approach_distance_m, &obstacles),
        "the blind grasp's pad must come down on the slab"
    );
    let clear = choose_grasp_among(
        &target.grasps,
        &rest,
        cfg.max_tilt_rad,
        &obstacles,
        cfg.physics.approach_distance_m,
    )
    .expect("another grasp of the can clears the slab");
    assert!(hand_clears(
        &clear,
        g,
        cfg.physics.approach_distance_m,
        &obstacles
    ));

    // In the physics, the blind grasp lands on the slab and the trial fails as collided.
    let mut w = SimWorld::new(&target.shape, &rest, &target.physics(&cfg.physics)).unwrap();
    w.add_clutter(&wall, &wall_pose, cfg.physics.density_kg_m3);
    let e = w.execute(&blind, g);
    assert!(
        e.hit_clutter && e.failure == Some(FailureReason::Collided),
        "{e:?}"
    );
}
