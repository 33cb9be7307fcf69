//! Why a pose ends turned: for every GT-masked object of a split, the estimate with the ICP
//! and the turns, its rotation error, and the turns' score ([`cfpose_geom::turns::score`]:
//! inlier share, colour correlation, free-space share) of the chosen pose beside the score of the GT pose
//! fitted by the same ICP. A wrong pose that scores below the GT is a search miss (the
//! hypotheses never reached it); one that scores above it is a scoring miss (the depth and
//! colours cannot tell them apart).
//!
//! It ends with the ADD(-S) of the estimates (ADD-S for symmetric objects) as the mean of
//! `max(0, 1 - e / 10 cm)` (the AUC without the curve's steps) and the count under 2 cm.
//! `ROUNDS=K` sets [`TurnConfig::rounds`], `FREE_SPACE=W` [`TurnConfig::free_space_weight`];
//! `ONLY=S,I,O` looks at that object alone and prints the turns' start and their outcome;
//! `SPLAT_DIR=DIR` writes per object the observed
//! colours at its cloud points beside its model's colours there under the GT pose (to check
//! that a texture is mapped the right way round).
//!
//! `cargo run --release -p cfpose-net --example turn_diag -- DATASET SPLIT WEIGHTS`

use cfpose_data::Dataset;
use cfpose_data::sample::{Sample, SampleOutcome, SampleSet, SampleSetConfig};
use cfpose_geom::icp::{IcpConfig, IcpModel, refine};
use cfpose_geom::metrics::{AdiDirection, add, adi_brute_force};
use cfpose_geom::pose::re;
use cfpose_geom::turns::{TurnConfig, score};
use cfpose_geom::{Pose, Vec3};
use cfpose_net::infer::{EstimateOptions, Estimator, observed_colours, observed_points};
use nalgebra::Vector3;

/// Writes `DIR/S_I_O.png`: the crop's observed colours at its cloud points (left) beside the
/// colour of the nearest model point under `pose` (right), each point a 3x3 block.
fn splat(
    dir: &str,
    s: &Sample,
    obs: &[Vec3],
    rgb: Option<&[[f32; 3]]>,
    pts: &[Vec3],
    cols: &[[u8; 3]],
    pose: &Pose,
) -> Result<(), Box<dyn std::error::Error>> {
    let Some(rgb) = rgb else { return Ok(()) };
    let (h, w) = (s.crop_hw.0, s.crop_hw.1);
    let mut img = image::RgbImage::new(2 * w, h);
    let model: Vec<Vector3<f64>> = pts
        .iter()
        .map(|p| pose.r * Vector3::from(*p) + pose.t)
        .collect();
    // The observed colours rescaled to 0..255 by their own range.
    let hi = rgb.iter().flatten().fold(1e-6f32, |a, &b| a.max(b));
    for ((&idx, o), c) in s.choose.iter().zip(obs).zip(rgb) {
        let (row, col) = ((idx as u32) / w, (idx as u32) % w);
        let q = Vector3::from(*o);
        let (j, _) = model
            .iter()
            .enumerate()
            .map(|(j, m)| (j, (m - q).norm_squared()))
            .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a });
        let oc = image::Rgb(c.map(|v| (255.0 * v / hi).clamp(0.0, 255.0) as u8));
        let mc = image::Rgb(cols[j]);
        for dy in 0..3u32 {
            for dx in 0..3u32 {
                let (y, x) = ((row + dy).saturating_sub(1), (col + dx).saturating_sub(1));
                if y < h && x < w {
                    img.put_pixel(x, y, oc);
                    img.put_pixel(w + x, y, mc);
                }
            }
        }
    }
    std::fs::create_dir_all(dir)?;
    img.save(format!(
        "{dir}/{}_{}_{}.png",
        s.id.scene_id, s.id.im_id, s.obj_id
    ))?;
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let (Some(root), Some(split), Some(weights)) = (args.get(1), args.get(2), args.get(3)) else {
        return Err("usage: turn_diag DATASET SPLIT WEIGHTS".into());
    };
    let ds = Dataset::open(root.as_ref(), None, split, None)?;
    let icp = IcpConfig::default();
    let mut turns = TurnConfig::default();
    if let Some(r) = std::env::var("ROUNDS").ok().and_then(|v| v.parse().ok()) {
        turns.rounds = r;
    }
    if let Some(w) = std::env::var("FREE_SPACE")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        turns.free_space_weight = w;
    }
    let est = Estimator::load(weights.as_ref(), tch::Device::Cpu)?.with_options(EstimateOptions {
        icp: Some(icp),
        turns: Some(turns),
        ..EstimateOptions::default()
    });
    // `ONLY=S,I,O`: that object alone, with the turns' start (the pose before them) and
    // what they chose.
    let only: Option<Vec<u64>> = std::env::var("ONLY")
        .ok()
        .map(|v| v.split(',').filter_map(|x| x.parse().ok()).collect());
    let before = only
        .as_ref()
        .map(|_| {
            Estimator::load(weights.as_ref(), tch::Device::Cpu).map(|e| {
                e.with_options(EstimateOptions {
                    icp: Some(icp),
                    turns: None,
                    ..EstimateOptions::default()
                })
            })
        })
        .transpose()?;
    let mut sc = SampleSetConfig::reference(ds.format, est.sample_config(est.trained_crop), false);
    sc.classes = Some(est.obj_ids());
    let set = SampleSet::new(ds, sc)?;
    let models: &std::collections::BTreeMap<u32, IcpModel> = est.icp_models();
    let points = est.object_points.clone().unwrap_or_default();
    println!(
        "scene im obj | rot err deg  ADD cm | chosen: inl colour free total | GT+ICP: inl colour free total | verdict"
    );
    let (mut search, mut scoring, mut right) = (0, 0, 0);
    // ADD(-S) of each estimate, metres.
    let mut errors: Vec<f64> = Vec::new();
    for i in 0..set.len() {
        let SampleOutcome::Sample(s) = set.get(i, 0)? else {
            continue;
        };
        let (Some(gt), Some(model), Some(pts)) =
            (s.pose, models.get(&s.obj_id), points.get(&s.obj_id))
        else {
            continue;
        };
        if let (Some(o), Some(b)) = (&only, &before) {
            let id = [
                u64::from(s.id.scene_id),
                u64::from(s.id.im_id),
                u64::from(s.obj_id),
            ];
            if o.as_slice() != id {
                continue;
            }
            let start = b.estimate_samples(std::slice::from_ref(&*s), 2)?[0].pose;
            let (obs, rgb) = (observed_points(&s), observed_colours(&s));
            let out = cfpose_geom::turns::best_turn(
                model,
                &obs,
                rgb.as_deref(),
                s.view.as_ref(),
                &start,
                &icp,
                &turns,
            );
            println!(
                "start: rot err {:.1} deg, {:?}\nchosen after {} rounds: rot err {:.1} deg, {:?}",
                re(&start.r, &gt.r).to_degrees(),
                out.start,
                out.rounds,
                re(&out.pose.r, &gt.r).to_degrees(),
                out.chosen
            );
        }
        let chosen = est.estimate_samples(std::slice::from_ref(&*s), 2)?[0].pose;
        let (obs, rgb) = (observed_points(&s), observed_colours(&s));
        let score_of = |pose| score(model, &obs, rgb.as_deref(), s.view.as_ref(), pose, &turns);
        let sc_chosen = score_of(&chosen);
        let gt_fit = refine(model, &obs, &gt, &icp).pose;
        let sc_gt = score_of(&gt_fit);
        let err_deg = re(&chosen.r, &gt.r).to_degrees();
        let add_cm = 100.0 * add(&chosen, &gt, pts);
        let verdict = if add_cm < 2.0 {
            right += 1;
            "ok"
        } else if sc_gt.total > sc_chosen.total + turns.margin {
            search += 1;
            "SEARCH"
        } else {
            scoring += 1;
            "SCORING"
        };
        if let (Ok(dir), Some(cols)) = (
            std::env::var("SPLAT_DIR"),
            est.point_colours.as_ref().and_then(|c| c.get(&s.obj_id)),
        ) {
            splat(&dir, &s, &obs, rgb.as_deref(), pts, cols, &gt_fit)?;
        }
        errors.push(if s.symmetric {
            adi_brute_force(&chosen, &gt, pts, AdiDirection::GtToEst)
        } else {
            add(&chosen, &gt, pts)
        });
        let c = |x: Option<f64>| x.map_or("  -  ".to_string(), |v| format!("{v:5.2}"));
        println!(
            "{:5} {:3} {:3} | {:7.1} {:7.1} | {:5.2} {} {} {:5.2} | {:5.2} {} {} {:5.2} | {verdict} | GT free {}",
            s.id.scene_id,
            s.id.im_id,
            s.obj_id,
            err_deg,
            add_cm,
            sc_chosen.inliers,
            c(sc_chosen.colour),
            c(sc_chosen.free),
            sc_chosen.total,
            sc_gt.inliers,
            c(sc_gt.colour),
            c(sc_gt.free),
            sc_gt.total,
            c(score(model, &obs, None, s.view.as_ref(), &gt, &turns).free),
        );
    }
    let n = errors.len().max(1) as f64;
    println!(
        "ADD(-S): mean of max(0, 1 - e / 10 cm) {:.1}, < 2 cm {} of {}",
        100.0 * errors.iter().map(|e| (1.0 - e / 0.1).max(0.0)).sum::<f64>() / n,
        errors.iter().filter(|&&e| e < 0.02).count(),
        errors.len()
    );
    println!(
        "ADD < 2 cm: {right}; wrong with the GT scoring higher (search): {search}; wrong and scoring as high (scoring): {scoring}"
    );
    Ok(())
}
