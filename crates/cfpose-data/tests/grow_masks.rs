//! `masks::grow_into_model` with `camera::splat_depth` on a rendered frame: an object whose
//! segment lost half its pixels gets them back from its model at its pose, and takes
//! nothing of the other objects or the background; at a pose that is off it takes little.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use cfpose_data::masks::{BACKGROUND, LabelMap, grow_into_model};
use cfpose_data::objects::builtin_objects;
use cfpose_data::synth::example_frame;
use cfpose_geom::camera::splat_depth;
use cfpose_geom::icp::IcpModel;
use cfpose_geom::{Pose, Vec3};

/// Each object of the frame cut to the left half of its pixels, grown from its model at
/// `pose_of(instance)`: (pixels given back that were cut, pixels taken that are not the
/// object's, pixels cut) summed over the objects.
fn grow_cut_halves(pose_of: &dyn Fn(&Pose) -> Pose) -> (usize, usize, usize) {
    let ex = example_frame(320, 240, 4, 21).unwrap();
    let (w, h) = (ex.frame.width(), ex.frame.height());
    let objects = builtin_objects();
    let (mut back, mut foreign, mut cut) = (0, 0, 0);
    for inst in &ex.instances {
        let mut labels = vec![BACKGROUND; (w * h) as usize];
        for o in &ex.instances {
            for (l, &on) in labels.iter_mut().zip(&o.mask) {
                if on {
                    *l = o.obj_id;
                }
            }
        }
        let mut xs: Vec<u32> = (0..labels.len())
            .filter(|&i| inst.mask[i])
            .map(|i| i as u32 % w)
            .collect();
        xs.sort_unstable();
        let mid = xs[xs.len() / 2];
        let mut removed = vec![false; labels.len()];
        for (i, l) in labels.iter_mut().enumerate() {
            if inst.mask[i] && i as u32 % w > mid && ex.frame.depth_valid(i) {
                *l = BACKGROUND;
                removed[i] = true;
            }
        }
        cut += removed.iter().filter(|&&r| r).count();
        let mut map = LabelMap::new(w, h, labels.clone()).unwrap();
        let mesh = &objects
            .iter()
            .find(|o| o.obj_id == inst.obj_id)
            .unwrap()
            .mesh;
        let points: Vec<Vec3> = mesh.surface_points(3000, u64::from(inst.obj_id));
        let model = IcpModel::new(&points);
        let pose = pose_of(&inst.pose);
        let depth = splat_depth(
            points.iter().map(|p| pose.transform(p)),
            &ex.intrinsics,
            w,
            h,
            model.spacing(),
        );
        grow_into_model(&mut map, inst.obj_id, &ex.frame.depth_m, &depth, 0.01);
        for (i, (&after, &before)) in map.labels.iter().zip(&labels).enumerate() {
            if after != before {
                assert_eq!(before, BACKGROUND, "pixel {i} of another object taken");
                if removed[i] {
                    back += 1;
                } else if !inst.mask[i] {
                    foreign += 1;
                }
            }
        }
    }
    (back, foreign, cut)
}

#[test]
fn a_segment_cut_in_half_grows_back_from_its_model_at_its_pose() {
    let (back, foreign, cut) = grow_cut_halves(&|p| *p);
    assert!(cut > 500, "{cut} pixels cut");
    assert!(
        back as f64 > 0.9 * cut as f64,
        "{back} of {cut} cut pixels given back"
    );
    assert!(
        (foreign as f64) < 0.05 * cut as f64,
        "{foreign} pixels of the table or background taken ({cut} cut)"
    );
}

#[test]
fn at_a_pose_3_cm_off_the_model_gives_back_little() {
    let (back, _, cut) =
        grow_cut_halves(&|p| Pose::new(p.r, p.t + nalgebra::Vector3::new(0.0, 0.0, 0.03)));
    assert!(
        (back as f64) < 0.2 * cut as f64,
        "{back} of {cut} cut pixels given back by a pose 3 cm behind the object"
    );
}
