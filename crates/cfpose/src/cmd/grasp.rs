//! `cfpose grasp`: the paper's grasping experiment (Table IV) in simulation (issue 14). Each
//! object is dropped on a table at the protocol's placements (5 locations x 4 orientations by
//! default) and settles in rapier3d; a camera renders it; each perception row (ground truth,
//! injected error, or a weights folder with and without its refiner) gives a pose; the best
//! reachable antipodal grasp under that pose is run by a two-finger gripper on the object at
//! its true pose. Writes `table.md`, `grasp_report.json` (every trial), the injected-error
//! curves `sweep_translation.png` / `sweep_rotation.png`, and `strip.png` (one success, one
//! failure: the camera's view before and after).
//!
//! `cfpose grasp --objects builtin --out runs/grasp` runs the ground-truth row and the sweeps;
//! add `--weights DIR` (repeatable, `NAME=DIR`) for perception rows.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use cfpose_data::masks::InstanceMask;
use cfpose_data::mesh::LengthUnit;
use cfpose_data::objects::builtin_objects;
use cfpose_data::synth::load_object_dir;
use cfpose_geom::{Pose, Symmetries};
use cfpose_net::infer::{EstimateOptions, Estimator};
use cfpose_sim::grasp::{
    GRASPS_FILE, GRASPS_FORMAT_VERSION, GraspFile, GraspSet, GripperGeometry, PlannerConfig,
    read_grasp_file, write_grasp_file,
};
use cfpose_sim::masses::{assign_masses, read_masses};
use cfpose_sim::physics::CollisionShape;
use cfpose_sim::report::{
    GraspReport, ObjectResult, Row, Sweep, SweepPoint, format_sanity, format_table, write_report,
    write_strip, write_sweep_chart,
};
use cfpose_sim::trial::{
    GroundTruth, InjectedError, Observation, Perception, Placement, SimObject, TrialConfig,
    TrialRecord, hand_boxes, protocol_placements, random_placements, render_scene,
    run_trials_among,
};
use clap::Args;

use super::args::{DEFAULT_SEED, IcpArgs, RuntimeArgs};
use super::predict::DEFAULT_SEG_DIR;

/// Where `--objects builtin` stores its grasps (the built-in set has no folder of its own).
const BUILTIN: &str = "builtin";
pub const REPORT_FILE: &str = "grasp_report.json";
pub const TABLE_FILE: &str = "table.md";
pub const STRIP_FILE: &str = "strip.png";
/// Ground-truth grasps of an object the hand can hold must succeed this often (percent) over
/// the trials whose resting pose leaves a grasp reachable from above, or the simulation is
/// wrong for it (issue 14's sanity row); below it, a line says so, and `table.md` shows the
/// check per object.
pub const GT_SANITY_PCT: f64 = 95.0;

#[derive(Debug, Args)]
pub struct GraspArgs {
    /// `builtin` (the nine built-in objects) or a BOP models folder (`cfpose models --out`,
    /// millimetre PLYs); grasps are planned once and stored there as `grasps.json`.
    #[arg(long, default_value = BUILTIN)]
    pub objects: String,
    /// Only these object ids, comma-separated (default: every object).
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<u32>,
    /// A weights folder (`cfpose train --out`), one perception row each; `NAME=DIR` names the
    /// row (default: the folder name). Repeatable. With a refiner, a second row without it.
    #[arg(long = "weights")]
    pub weights: Vec<String>,
    /// Segmentation weights for the perception rows [default: WEIGHTS/segmentation].
    #[arg(long)]
    pub seg: Option<PathBuf>,
    /// Give the estimator the rendered ground-truth masks instead of segmenting.
    #[arg(long)]
    pub gt_masks: bool,
    /// Refiner iterations of the refined rows.
    #[arg(long, default_value_t = 2)]
    pub refine: usize,
    /// With --icp, one more row per weights folder: refined, then the depth ICP.
    #[command(flatten)]
    pub icp: IcpArgs,
    /// Random table locations per object (the paper: 5).
    #[arg(long, default_value_t = 5)]
    pub locations: usize,
    /// Random orientations per object, each tried at every location (the paper: 4).
    #[arg(long, default_value_t = 4)]
    pub orientations: usize,
    /// Trials per object with independent random placements, instead of the protocol.
    #[arg(long)]
    pub trials: Option<usize>,
    /// Leave out the ground-truth row.
    #[arg(long)]
    pub no_gt: bool,
    /// Clutter: this many other objects of the run (`--objects`, `--only`) dropped around
    /// the target in every trial. They occlude it, the planner keeps the hand clear of them,
    /// and running into one fails the trial as collided.
    #[arg(long, default_value_t = 0)]
    pub clutter: usize,
    /// Injected translation errors of the sweep, centimetres, comma-separated ('' = no
    /// sweep).
    #[arg(long, value_parser = parse_levels, default_value = "0,0.5,1,1.5,2,3,4,5")]
    pub sweep_translation_cm: Levels,
    /// Injected rotation errors of the sweep, degrees, comma-separated ('' = no sweep).
    #[arg(long, value_parser = parse_levels, default_value = "0,5,10,15,20,30,45")]
    pub sweep_rotation_deg: Levels,
    /// Collision shape of the objects: `auto` (the hull unless the mesh fills less than 90 %
    /// of it), `hull`, or `decomposition` (V-HACD).
    #[arg(long, default_value = "auto")]
    pub collision: CollisionShape,
    /// Object density, kg/m^3 (mass = density x collision volume).
    #[arg(long)]
    pub density: Option<f64>,
    /// Real object masses: a JSON object from object name or id to kilograms, e.g.
    /// assets/ycbv_masses.json (the YCB object set's published masses). Objects it does not
    /// name get the density's mass.
    #[arg(long)]
    pub masses: Option<PathBuf>,
    /// How far each pad opens beyond the grasp's contact before the approach, centimetres
    /// (capped at the full opening). Default: the hand opens fully.
    #[arg(long)]
    pub pad_clearance_cm: Option<f64>,
    /// Force limit of each finger motor, newtons.
    #[arg(long)]
    pub grip_force: Option<f64>,
    /// Plan the grasps again even when `grasps.json` holds them.
    #[arg(long)]
    pub replan: bool,
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub runtime: RuntimeArgs,
}

/// Non-negative error levels of a sweep (one clap value, so '' means none).
#[derive(Debug, Clone, PartialEq)]
pub struct Levels(pub Vec<f64>);

fn parse_levels(s: &str) -> Result<Levels, String> {
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| match t.parse::<f64>() {
            Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
            _ => Err(format!("{t:?} is not a non-negative error level")),
        })
        .collect::<Result<_, _>>()
        .map(Levels)
}

/// A weights folder as a perception.
struct NetPerception<'a> {
    est: &'a Estimator,
    name: String,
    gt_masks: bool,
}

impl Perception for NetPerception<'_> {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn needs_frame(&self) -> bool {
        true
    }
    fn estimate(&self, obs: &Observation<'_>) -> cfpose_sim::Result<Option<Pose>> {
        let err = |reason: String| cfpose_sim::SimError::Perception {
            name: self.name.clone(),
            reason,
        };
        let frame = obs
            .frame
            .ok_or_else(|| err("no frame was rendered".into()))?;
        let masks: Option<Vec<InstanceMask>> = if self.gt_masks {
            Some(vec![obs.gt_mask.cloned().ok_or_else(|| {
                err("no ground-truth mask was rendered".into())
            })?])
        } else {
            None
        };
        let poses = self
            .est
            .estimate(frame, obs.intrinsics, masks.as_deref())
            .map_err(|e| err(e.to_string()))?;
        Ok(poses
            .into_iter()
            .filter(|p| p.obj_id == obs.obj_id)
            .max_by(|a, b| a.confidence.total_cmp(&b.confidence))
            .map(|p| p.pose))
    }
}

fn is_symmetric(s: &Symmetries) -> bool {
    !s.discrete.is_empty() || !s.continuous.is_empty()
}

struct Loaded {
    obj_id: u32,
    name: String,
    mesh: cfpose_data::mesh::Mesh,
    texture: Option<image::RgbImage>,
    symmetric: bool,
}

fn load_objects(args: &GraspArgs) -> anyhow::Result<(Vec<Loaded>, PathBuf)> {
    let (all, grasp_path): (Vec<Loaded>, PathBuf) = if args.objects == BUILTIN {
        let objs = builtin_objects()
            .into_iter()
            .map(|o| Loaded {
                obj_id: o.obj_id,
                name: o.name.to_string(),
                symmetric: is_symmetric(&o.symmetries),
                mesh: o.mesh,
                texture: o.texture,
            })
            .collect();
        (objs, args.out.join(GRASPS_FILE))
    } else {
        let dir = PathBuf::from(&args.objects);
        let objs = load_object_dir(&dir, LengthUnit::Millimetre)
            .with_context(|| format!("--objects: loading the model set {}", dir.display()))?
            .into_iter()
            .map(|o| Loaded {
                obj_id: o.obj_id,
                symmetric: is_symmetric(&o.symmetries),
                name: o.name,
                mesh: o.mesh,
                texture: o.texture,
            })
            .collect();
        (objs, dir.join(GRASPS_FILE))
    };
    let objs: Vec<Loaded> = all
        .into_iter()
        .filter(|o| args.only.is_empty() || args.only.contains(&o.obj_id))
        .collect();
    for id in &args.only {
        if !objs.iter().any(|o| o.obj_id == *id) {
            bail!("--only: object id {id} is not in {}", args.objects);
        }
    }
    Ok((objs, grasp_path))
}

/// Every object ready for trials: its stored grasps when `grasps.json` holds them for this
/// planner, else planned now and stored (beside the models, or in `out` when that folder is
/// read-only).
fn sim_objects(
    loaded: Vec<Loaded>,
    path: &Path,
    out: &Path,
    planner: &PlannerConfig,
    replan: bool,
) -> anyhow::Result<Vec<SimObject>> {
    let stored = if replan { None } else { read_grasp_file(path)? };
    let mut file = stored.unwrap_or(GraspFile {
        format_version: GRASPS_FORMAT_VERSION,
        objects: Vec::new(),
    });
    let mut changed = false;
    let mut objects = Vec::new();
    for o in loaded {
        let have: Option<GraspSet> = file
            .objects
            .iter()
            .find(|s| s.obj_id == o.obj_id && s.name == o.name && s.planner == *planner)
            .cloned();
        let planned = have.is_none();
        let t = std::time::Instant::now();
        let obj = SimObject::new(
            o.obj_id,
            &o.name,
            o.mesh,
            o.texture,
            o.symmetric,
            planner,
            have,
        )
        .with_context(|| format!("collision shape and grasps of {}", o.name))?;
        if planned {
            tracing::info!(
                obj = %obj.name,
                grasps = obj.grasps.grasps.len(),
                seconds = t.elapsed().as_secs_f64(),
                "planned grasps"
            );
            file.objects.retain(|x| x.obj_id != obj.obj_id);
            file.objects.push(obj.grasps.clone());
            changed = true;
        }
        objects.push(obj);
    }
    if changed {
        file.objects.sort_by_key(|s| s.obj_id);
        if let Err(e) = write_grasp_file(path, &file) {
            let fallback = out.join(GRASPS_FILE);
            tracing::warn!(
                "cannot store grasps beside the models ({e}); writing {}",
                fallback.display()
            );
            write_grasp_file(&fallback, &file)?;
        }
    }
    Ok(objects)
}

fn placements(args: &GraspArgs, cfg: &TrialConfig, obj_id: u32) -> Vec<Placement> {
    match args.trials {
        Some(n) => random_placements(n, cfg.region_half_m, args.seed, obj_id),
        None => protocol_placements(
            args.locations,
            args.orientations,
            cfg.region_half_m,
            args.seed,
            obj_id,
        ),
    }
}

fn run_row(
    args: &GraspArgs,
    cfg: &TrialConfig,
    objects: &[SimObject],
    perception: &dyn Perception,
) -> anyhow::Result<Row> {
    let mut results = Vec::new();
    for o in objects {
        let trials = if o.grasps.graspable() {
            run_trials_among(
                o,
                objects,
                &placements(args, cfg, o.obj_id),
                args.seed,
                cfg,
                perception,
            )
            .with_context(|| format!("{} on {}", perception.name(), o.name))?
            .into_iter()
            .map(|t| t.record)
            .collect()
        } else {
            Vec::new()
        };
        let r = ObjectResult {
            obj_id: o.obj_id,
            name: o.name.clone(),
            graspable: o.grasps.graspable(),
            ungraspable_reason: o.grasps.ungraspable_reason.clone(),
            trials,
        };
        tracing::info!(row = %perception.name(), obj = %o.name, cell = %r.cell(), "grasped");
        results.push(r);
    }
    Ok(Row {
        variant: perception.name(),
        objects: results,
    })
}

fn sweep(
    args: &GraspArgs,
    cfg: &TrialConfig,
    objects: &[SimObject],
    kind: &str,
    levels: &[f64],
) -> anyhow::Result<Sweep> {
    let mut points = Vec::new();
    let mut rows = Vec::new();
    for &level in levels {
        let p = if kind == "rotation" {
            InjectedError {
                translation_m: 0.0,
                rotation_rad: level,
            }
        } else {
            InjectedError {
                translation_m: level,
                rotation_rad: 0.0,
            }
        };
        let row = run_row(args, cfg, objects, &p)?;
        points.push(SweepPoint {
            level,
            objects: row
                .objects
                .iter()
                .filter(|o| o.graspable)
                .map(|o| (o.obj_id, o.name.clone(), o.successes(), o.trials.len()))
                .collect(),
        });
        rows.push(row);
    }
    Ok(Sweep {
        kind: kind.to_string(),
        points,
        rows,
    })
}

/// One success and one failure (the first of each; perception rows first, then the ground
/// truth, then the sweeps): the camera's view at perception time and after the hold, side by
/// side.
fn strip(
    out: &Path,
    rows: &[Row],
    sweeps: &[Sweep],
    objects: &[SimObject],
    cfg: &TrialConfig,
) -> anyhow::Result<()> {
    let all: Vec<&TrialRecord> = rows
        .iter()
        .rev()
        .chain(sweeps.iter().flat_map(|s| s.rows.iter()))
        .flat_map(|r| r.objects.iter().flat_map(|o| o.trials.iter()))
        .collect();
    let pick = |ok: bool| {
        all.iter()
            .find(|t| t.success == ok && t.execution.is_some())
            .or_else(|| all.iter().find(|t| t.success == ok))
            .copied()
    };
    let mut frames = Vec::new();
    for t in [pick(true), pick(false)].into_iter().flatten() {
        let Some(obj) = objects.iter().find(|o| o.obj_id == t.obj_id) else {
            continue;
        };
        // The clutter where it rested (the record keeps no end poses for it).
        let clutter: Vec<(&SimObject, Pose)> = t
            .clutter
            .iter()
            .filter_map(|c| {
                let o = objects.iter().find(|o| o.obj_id == c.obj_id)?;
                Some((o, c.world_t_obj))
            })
            .collect();
        let (before, _) = render_scene(
            obj,
            &t.world_t_obj_true,
            &clutter,
            &cfg.camera,
            None,
            &[],
            t.seed,
        )?;
        frames.push(before.rgb);
        if let Some(e) = &t.execution {
            let boxes = hand_boxes(obj, e);
            let (after, _) = render_scene(
                obj,
                &e.final_world_t_obj,
                &clutter,
                &cfg.camera,
                None,
                &boxes,
                t.seed,
            )?;
            frames.push(after.rgb);
        }
    }
    if frames.is_empty() {
        tracing::warn!("no trials to draw; no picture strip");
        return Ok(());
    }
    write_strip(&out.join(STRIP_FILE), &frames)?;
    Ok(())
}

fn parse_weights(spec: &str) -> (String, PathBuf) {
    match spec.split_once('=') {
        Some((name, dir)) if !name.is_empty() => (name.to_string(), PathBuf::from(dir)),
        _ => {
            let p = PathBuf::from(spec);
            let name = p
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| spec.to_string());
            (name, p)
        }
    }
}

pub fn run(args: &GraspArgs) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut cfg = TrialConfig::default();
    if let Some(d) = args.density {
        cfg.physics.density_kg_m3 = d;
    }
    if let Some(f) = args.grip_force {
        cfg.physics.grip_force_n = f;
    }
    cfg.physics.validate().context("--density / --grip-force")?;
    cfg.clutter.count = args.clutter;
    let mut gripper = GripperGeometry::default();
    if let Some(c) = args.pad_clearance_cm {
        gripper.clearance_m = c / 100.0;
    }
    gripper.validate().context("--pad-clearance-cm")?;
    let planner = PlannerConfig {
        gripper,
        collision: args.collision,
        ..PlannerConfig::default()
    };
    // Read before the grasps are planned: a bad file fails at once.
    let masses = match &args.masses {
        Some(path) => Some((path, read_masses(path).context("--masses")?)),
        None => None,
    };
    let (loaded, grasp_path) = load_objects(args)?;
    let objects = sim_objects(loaded, &grasp_path, &args.out, &planner, args.replan)?;
    let objects = match &masses {
        Some((path, masses)) => {
            let (objects, unused) = assign_masses(objects, masses, path).context("--masses")?;
            if !unused.is_empty() {
                tracing::warn!(
                    "--masses {}: {} name no object of this run (--objects, --only): {}",
                    path.display(),
                    unused.len(),
                    unused.join(", ")
                );
            }
            for o in &objects {
                match o.mass_kg {
                    Some(kg) => tracing::info!(obj = %o.name, kg, "mass from --masses"),
                    None => tracing::info!(
                        obj = %o.name,
                        kg = o.volume_m3() * cfg.physics.density_kg_m3,
                        "not in --masses: mass from the density"
                    ),
                }
            }
            objects
        }
        None => objects,
    };
    for o in objects.iter().filter(|o| !o.grasps.graspable()) {
        tracing::warn!(obj = %o.name, reason = ?o.grasps.ungraspable_reason, "ungraspable");
    }

    let mut rows = Vec::new();
    if !args.no_gt {
        let gt = run_row(args, &cfg, &objects, &GroundTruth)?;
        for o in gt.objects.iter().filter(|o| o.graspable) {
            let unreachable = o.trials.len() - o.reachable();
            if unreachable > 0 {
                println!(
                    "sanity: {unreachable} of {} resting poses of {} leave no grasp reachable \
                     from above; the check counts the other {}",
                    o.trials.len(),
                    o.name,
                    o.reachable()
                );
            }
            if let Some(p) = o.reachable_success_pct().filter(|p| *p < GT_SANITY_PCT) {
                println!(
                    "sanity: ground-truth grasps of {} succeed on {p:.1} % < {GT_SANITY_PCT} % \
                     of the trials with a reachable grasp (failures: {:?})",
                    o.name,
                    o.failure_counts()
                );
            }
        }
        rows.push(gt);
    }
    if !args.weights.is_empty() {
        let device = args.runtime.apply()?;
        for spec in &args.weights {
            let (name, dir) = parse_weights(spec);
            let mut est = Estimator::load(&dir, device)
                .with_context(|| format!("--weights: loading {}", dir.display()))?;
            args.icp.warn_if_unusable(&est, &dir);
            for o in &objects {
                if est.object_name(o.obj_id).is_none() {
                    bail!(
                        "--weights {}: object id {} ({}) is not one these weights know (they \
                         know {:?})",
                        dir.display(),
                        o.obj_id,
                        o.name,
                        est.obj_ids()
                    );
                }
            }
            if !args.gt_masks {
                let seg = args
                    .seg
                    .clone()
                    .unwrap_or_else(|| dir.join(DEFAULT_SEG_DIR));
                est = est.with_segmenter_from(&seg).with_context(|| {
                    format!(
                        "loading segmentation weights from {} (pass --seg DIR or --gt-masks)",
                        seg.display()
                    )
                })?;
            }
            let refine = if est.has_refiner() { args.refine } else { 0 };
            let mut variants = vec![(refine, None, None)];
            if let Some(icp) = args.icp.config()? {
                variants.push((refine, Some(icp), args.icp.turns_config()?));
            }
            if refine > 0 {
                variants.push((0, None, None));
            }
            for (refine, icp, turns) in variants {
                est.options = EstimateOptions {
                    refine,
                    seed: args.seed,
                    icp,
                    turns,
                    ..EstimateOptions::default()
                };
                let mut suffix = match (est.has_refiner(), refine) {
                    (false, _) => String::new(),
                    (true, 0) => " (no refiner)".into(),
                    (true, n) => format!(" (refiner x{n})"),
                };
                if icp.is_some() {
                    suffix.push_str(" + ICP");
                }
                if turns.is_some() {
                    suffix.push_str(" + turns");
                }
                let masks = if args.gt_masks { ", gt masks" } else { "" };
                let p = NetPerception {
                    est: &est,
                    name: format!("{name}{suffix}{masks}"),
                    gt_masks: args.gt_masks,
                };
                let mut row_cfg = cfg;
                row_cfg.always_render = true;
                rows.push(run_row(args, &row_cfg, &objects, &p)?);
            }
        }
    }
    let mut sweeps = Vec::new();
    let t_levels: Vec<f64> = args
        .sweep_translation_cm
        .0
        .iter()
        .map(|c| c / 100.0)
        .collect();
    let r_levels: Vec<f64> = args
        .sweep_rotation_deg
        .0
        .iter()
        .map(|d| d.to_radians())
        .collect();
    for (kind, levels) in [("translation", t_levels), ("rotation", r_levels)] {
        if levels.is_empty() {
            continue;
        }
        let s = sweep(args, &cfg, &objects, kind, &levels)?;
        write_sweep_chart(&args.out.join(format!("sweep_{kind}.png")), &s)?;
        sweeps.push(s);
    }

    let mut table = format_table(&rows);
    if let Some(gt) = rows.iter().find(|r| r.variant == GroundTruth.name()) {
        table.push('\n');
        table.push_str(&format_sanity(gt, GT_SANITY_PCT));
    }
    cfpose_data::io::write_atomic(&args.out.join(TABLE_FILE), table.as_bytes())?;
    println!("{table}");
    for s in &sweeps {
        let unit = if s.kind == "rotation" { "deg" } else { "cm" };
        for p in &s.points {
            let (ok, n) = p
                .objects
                .iter()
                .fold((0, 0), |(a, b), o| (a + o.2, b + o.3));
            let level = if s.kind == "rotation" {
                p.level.to_degrees()
            } else {
                p.level * 100.0
            };
            if n > 0 {
                println!(
                    "sweep {} {level:.1} {unit}: {:.1} % ({ok}/{n})",
                    s.kind,
                    100.0 * ok as f64 / n as f64
                );
            }
        }
    }
    let all_trials: Vec<&TrialRecord> = rows
        .iter()
        .flat_map(|r| r.objects.iter().flat_map(|o| o.trials.iter()))
        .collect();
    if !all_trials.is_empty() {
        let n = all_trials.len() as f64;
        let mean = |f: fn(&TrialRecord) -> f64| all_trials.iter().map(|t| f(t)).sum::<f64>() / n;
        println!(
            "per trial (mean of {n} trials of the table rows): settle {:.1} ms, render {:.1} ms, \
             estimate {:.1} ms, plan {:.2} ms, execute {:.1} ms, total {:.1} ms",
            mean(|t| t.timings.settle_s) * 1e3,
            mean(|t| t.timings.render_s) * 1e3,
            mean(|t| t.timings.estimate_s) * 1e3,
            mean(|t| t.timings.plan_s) * 1e3,
            mean(|t| t.timings.execute_s) * 1e3,
            mean(|t| t.timings.total_s()) * 1e3,
        );
    }
    strip(&args.out, &rows, &sweeps, &objects, &cfg)?;
    let report = GraspReport {
        seed: args.seed,
        config: serde_json::json!({
            "objects": args.objects,
            "collision": args.collision,
            "trial": cfg,
            "planner": planner,
            "gt_masks": args.gt_masks,
            "refine": args.refine,
            "icp": args.icp.icp,
            "protocol": match args.trials {
                Some(n) => format!("{n} random placements"),
                None => format!("{} locations x {} orientations", args.locations, args.orientations),
            },
        }),
        rows,
        sweeps,
    };
    write_report(&args.out.join(REPORT_FILE), &report)?;
    Ok(())
}
