//! What `cfpose grasp` writes (issue 14, "Output"): a table like the paper's Table IV (rows:
//! perception variants or weights folders; columns: objects; success % with the count), the
//! JSON of every trial, success-versus-injected-error curves, and a picture strip.

use std::path::Path;

use cfpose_data::plot::{ChartSpec, Series, write_line_chart, write_png_rgb8};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::error::{Result, SimError};
use crate::physics::FailureReason;
use crate::trial::TrialRecord;

/// One object's trials in one row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ObjectResult {
    pub obj_id: u32,
    pub name: String,
    /// False when the planner found no grasp for the hand (the object is reported, not run).
    pub graspable: bool,
    pub ungraspable_reason: Option<String>,
    pub trials: Vec<TrialRecord>,
}

impl ObjectResult {
    pub fn successes(&self) -> usize {
        self.trials.iter().filter(|t| t.success).count()
    }

    /// Success rate in percent; `None` without trials.
    pub fn success_pct(&self) -> Option<f64> {
        (!self.trials.is_empty())
            .then(|| 100.0 * self.successes() as f64 / self.trials.len() as f64)
    }

    /// The table cell: `85.0 (17/20)`, or `ungraspable`.
    pub fn cell(&self) -> String {
        match self.success_pct() {
            _ if !self.graspable => "ungraspable".into(),
            Some(p) => format!("{p:.1} ({}/{})", self.successes(), self.trials.len()),
            None => "-".into(),
        }
    }

    /// Trials in which a grasp was reachable under the pose the planner was given: all but
    /// those that failed as `no_reachable_grasp` or `not_detected`.
    pub fn reachable(&self) -> usize {
        self.trials
            .iter()
            .filter(|t| {
                !matches!(
                    t.failure,
                    Some(FailureReason::NoReachableGrasp | FailureReason::NotDetected)
                )
            })
            .count()
    }

    /// Success rate over [`Self::reachable`] trials in percent; `None` without any. On the
    /// ground-truth row this is what checks the simulator: a resting pose that leaves the hand
    /// no grasp from above (a bowl upside down, wider than the opening) says nothing about the
    /// physics.
    pub fn reachable_success_pct(&self) -> Option<f64> {
        let n = self.reachable();
        (n > 0).then(|| 100.0 * self.successes() as f64 / n as f64)
    }

    /// Trials per failure reason, in the order of first appearance.
    pub fn failure_counts(&self) -> Vec<(String, usize)> {
        let mut out: Vec<(String, usize)> = Vec::new();
        for f in self.trials.iter().filter_map(|t| t.failure) {
            match out.iter_mut().find(|(n, _)| n == f.as_str()) {
                Some((_, c)) => *c += 1,
                None => out.push((f.as_str().to_string(), 1)),
            }
        }
        out
    }
}

/// One row of the table: a perception variant over the objects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub variant: String,
    pub objects: Vec<ObjectResult>,
}

impl Row {
    /// Successes and trials over every graspable object.
    pub fn total(&self) -> (usize, usize) {
        self.objects
            .iter()
            .filter(|o| o.graspable)
            .fold((0, 0), |(s, n), o| (s + o.successes(), n + o.trials.len()))
    }
}

/// One point of an injected-error sweep: the error level and each object's success rate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepPoint {
    /// Metres for a translation sweep, radians for a rotation sweep.
    pub level: f64,
    /// `(obj_id, name, successes, trials)`.
    pub objects: Vec<(u32, String, usize, usize)>,
}

/// A success-versus-error curve set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sweep {
    /// `translation` or `rotation`.
    pub kind: String,
    pub points: Vec<SweepPoint>,
    /// Every trial of the sweep, one row per level.
    pub rows: Vec<Row>,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspReport {
    pub seed: u64,
    pub config: serde_json::Value,
    pub rows: Vec<Row>,
    pub sweeps: Vec<Sweep>,
}

/// An object's column or legend name: YCB names carry their own number
/// (`005_tomato_soup_can`); others get the id (`001_can`).
pub fn object_label(obj_id: u32, name: &str) -> String {
    if name.starts_with(|c: char| c.is_ascii_digit()) {
        name.to_string()
    } else {
        format!("{obj_id:03}_{name}")
    }
}

/// The Markdown table: one row per variant, one column per object, and the total.
pub fn format_table(rows: &[Row]) -> String {
    let Some(first) = rows.first() else {
        return String::new();
    };
    let mut s = String::from("| success % (n) |");
    for o in &first.objects {
        s.push_str(&format!(" {} |", object_label(o.obj_id, &o.name)));
    }
    s.push_str(" all |\n|---|");
    s.push_str(&"---|".repeat(first.objects.len() + 1));
    s.push('\n');
    for r in rows {
        s.push_str(&format!("| {} |", r.variant));
        for o in &r.objects {
            s.push_str(&format!(" {} |", o.cell()));
        }
        let (ok, n) = r.total();
        if n > 0 {
            s.push_str(&format!(
                " {:.1} ({ok}/{n}) |\n",
                100.0 * ok as f64 / n as f64
            ));
        } else {
            s.push_str(" - |\n");
        }
    }
    s
}

/// The ground-truth row as the simulator's check (issue 14's sanity row): per graspable
/// object, the trials, those whose resting pose left no grasp reachable from above, the
/// success rate over the rest, and whether it meets `bar_pct`.
pub fn format_sanity(row: &Row, bar_pct: f64) -> String {
    let mut s = format!(
        "| {} row, simulator check | trials | no grasp reachable at rest | success of the rest | ≥ {bar_pct:.0} % |\n\
         |---|---:|---:|---:|---|\n",
        row.variant
    );
    for o in row.objects.iter().filter(|o| o.graspable) {
        let n = o.trials.len();
        let (cell, ok) = match o.reachable_success_pct() {
            Some(p) => (
                format!("{p:.1} ({}/{})", o.successes(), o.reachable()),
                if p >= bar_pct { "yes" } else { "**no**" },
            ),
            None => ("-".into(), "-"),
        };
        s.push_str(&format!(
            "| {} | {n} | {} | {cell} | {ok} |\n",
            object_label(o.obj_id, &o.name),
            n - o.reachable()
        ));
    }
    s
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes the report as pretty JSON, atomically.
pub fn write_report(path: &Path, report: &GraspReport) -> Result<()> {
    let text = serde_json::to_string_pretty(report).map_err(|e| SimError::Parse {
        path: path.to_path_buf(),
        field: "report".into(),
        reason: e.to_string(),
    })?;
    cfpose_data::io::write_atomic(path, text.as_bytes())?;
    Ok(())
}

/// Reads a report written by [`write_report`].
pub fn read_report(path: &Path) -> Result<GraspReport> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    serde_json::from_str(&text).map_err(|e| SimError::Parse {
        path: path.to_path_buf(),
        field: "report".into(),
        reason: e.to_string(),
    })
}

/// Draws a sweep: success % against the error (cm or degrees), one line per object.
pub fn write_sweep_chart(path: &Path, sweep: &Sweep) -> Result<()> {
    let (scale, unit) = if sweep.kind == "rotation" {
        (180.0 / std::f64::consts::PI, "deg")
    } else {
        (100.0, "cm")
    };
    let mut series: Vec<Series> = Vec::new();
    for p in &sweep.points {
        for (obj_id, name, ok, n) in &p.objects {
            if *n == 0 {
                continue;
            }
            let label = object_label(*obj_id, name);
            let pt = (p.level * scale, 100.0 * *ok as f64 / *n as f64);
            match series.iter_mut().find(|s| s.name == label) {
                Some(s) => s.points.push(pt),
                None => series.push(Series {
                    name: label,
                    points: vec![pt],
                }),
            }
        }
    }
    let x_max = sweep
        .points
        .iter()
        .map(|p| p.level * scale)
        .fold(0.0, f64::max)
        .max(1e-6);
    let spec = ChartSpec {
        title: format!("Grasp success vs injected {} error", sweep.kind),
        x_label: format!("{} error ({unit})", sweep.kind),
        y_label: "success (%)".into(),
        x_range: (0.0, x_max),
        y_range: (0.0, 100.0),
    };
    Ok(write_line_chart(path, &spec, &series)?)
}

/// Places `frames` side by side (tops aligned, black padding) and writes one PNG.
pub fn write_strip(path: &Path, frames: &[RgbImage]) -> Result<()> {
    let w: u32 = frames.iter().map(|f| f.width()).sum();
    let h = frames.iter().map(|f| f.height()).max().unwrap_or(0);
    if w == 0 || h == 0 {
        return Err(SimError::Config {
            field: "strip",
            reason: "no frames to draw".into(),
        });
    }
    let mut out = RgbImage::new(w, h);
    let mut x0 = 0;
    for f in frames {
        for (x, y, p) in f.enumerate_pixels() {
            out.put_pixel(x0 + x, y, *p);
        }
        x0 += f.width();
    }
    Ok(write_png_rgb8(path, w, h, out.as_raw())?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::physics::SettleOutcome;
    use crate::trial::{Placement, StageTimes};

    fn record(trial: usize, success: bool, failure: Option<FailureReason>) -> TrialRecord {
        TrialRecord {
            obj_id: 3,
            name: "bowl".into(),
            perception: "gt".into(),
            trial,
            seed: 0,
            placement: Placement {
                location_index: 0,
                orientation_index: 0,
                xy_m: [0.0, 0.0],
                orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            },
            settle: SettleOutcome {
                steps: 1,
                at_rest: true,
                final_speed_m_s: 0.0,
                final_angular_rad_s: 0.0,
            },
            mass_kg: 0.1,
            world_t_obj_true: cfpose_geom::Pose::identity(),
            world_t_obj_est: None,
            add_m: None,
            adds_m: None,
            te_m: None,
            re_rad: None,
            grasp: None,
            execution: None,
            clutter: Vec::new(),
            success,
            failure,
            timings: StageTimes::default(),
        }
    }

    #[test]
    fn the_simulator_check_leaves_out_resting_poses_without_a_reachable_grasp() {
        // 20 trials: 5 upside down (no grasp reachable), 14 held, 1 slipped.
        let mut trials: Vec<TrialRecord> = (0..5)
            .map(|i| record(i, false, Some(FailureReason::NoReachableGrasp)))
            .collect();
        trials.extend((5..19).map(|i| record(i, true, None)));
        trials.push(record(19, false, Some(FailureReason::Slipped)));
        let bowl = ObjectResult {
            obj_id: 3,
            name: "bowl".into(),
            graspable: true,
            ungraspable_reason: None,
            trials,
        };
        assert_eq!(bowl.success_pct(), Some(70.0));
        assert_eq!(bowl.reachable(), 15);
        let p = bowl.reachable_success_pct().unwrap();
        assert!((p - 100.0 * 14.0 / 15.0).abs() < 1e-9, "{p}");
        let row = Row {
            variant: "gt".into(),
            objects: vec![bowl],
        };
        let t = format_sanity(&row, 95.0);
        assert!(
            t.contains("| 003_bowl | 20 | 5 | 93.3 (14/15) | **no** |"),
            "{t}"
        );
        let t = format_sanity(&row, 90.0);
        assert!(t.contains("| 93.3 (14/15) | yes |"), "{t}");
    }

    #[test]
    fn table_cells_count_successes_and_mark_ungraspable() {
        let rows = vec![Row {
            variant: "gt".into(),
            objects: vec![
                ObjectResult {
                    obj_id: 1,
                    name: "can".into(),
                    graspable: true,
                    ungraspable_reason: None,
                    trials: Vec::new(),
                },
                ObjectResult {
                    obj_id: 3,
                    name: "bowl".into(),
                    graspable: false,
                    ungraspable_reason: Some("wide".into()),
                    trials: Vec::new(),
                },
            ],
        }];
        let t = format_table(&rows);
        assert!(t.contains("| gt | - | ungraspable | - |"), "{t}");
        assert!(t.contains("001_can") && t.contains("003_bowl"), "{t}");
        assert_eq!(
            object_label(4, "005_tomato_soup_can"),
            "005_tomato_soup_can"
        );
    }
}
