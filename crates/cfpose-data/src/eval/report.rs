//! The evaluation report: per-object and pooled statistics, written as `report.json` (a
//! stable interface), `report.md` (a table like the paper's Tables I–II), `records.csv` (one
//! row per evaluated GT instance) and the accuracy-vs-threshold PNG.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use cfpose_geom::metrics::{self, YCB_2CM_M};
use serde::Serialize;
use serde_json::{Map, Value, json};

use super::{BOP_THRESHOLD_COUNT, EvalRecord, Evaluation, Metric, ReportPaths, TargetScores};
use crate::io::write_atomic;
use crate::{DataError, Result};

/// Percent per fraction: AUCs, rates and recalls are reported in percent, like the paper.
const PERCENT: f64 = 100.0;

/// The statistics of one object or of all objects pooled. Distances in metres, everything
/// else in percent; `None` is a value that is undefined (no instance found, metric not
/// computed) and is written as JSON `null`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stats {
    /// Evaluated GT instances (target slots), misses included.
    pub count: usize,
    /// Target slots no estimate filled.
    pub missed: usize,
    /// Mean ADD over found instances, metres.
    pub add_mean_m: Option<f64>,
    /// Mean ADD-S over found instances, metres.
    pub adi_mean_m: Option<f64>,
    /// VOCap AUC of ADD, percent.
    pub add_auc: Option<f64>,
    /// VOCap AUC of ADD-S, percent.
    pub adi_auc: Option<f64>,
    /// VOCap AUC of ADD(-S) (ADD-S for symmetric objects, ADD otherwise), percent.
    pub ad_auc: Option<f64>,
    /// ADD-S strictly below 2 cm, percent.
    pub adi_lt_2cm: Option<f64>,
    /// ADD(-S) strictly below 2 cm (ADD-S for symmetric objects, ADD otherwise), percent: with
    /// `ad_auc`, the paper's YCB-Video metrics.
    pub ad_lt_2cm: Option<f64>,
    /// ADD(-S) strictly below 0.1 diameter (BOP matching), percent.
    #[serde(rename = "ad_lt_0.1d")]
    pub ad_lt_01d: Option<f64>,
    /// BOP MSSD recall averaged over its 10 thresholds, percent.
    pub mssd_recall: Option<f64>,
    /// BOP MSPD recall averaged over its 10 thresholds, percent.
    pub mspd_recall: Option<f64>,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// `"gt_to_est"` or `"est_to_gt"`.
    pub adi_direction: &'static str,
    pub overall: Stats,
    /// Per object id.
    pub objects: BTreeMap<u32, Stats>,
    /// Object names and whether `ad` uses ADD-S for them, for the tables.
    pub object_names: BTreeMap<u32, (String, bool)>,
    /// Metrics that were computed.
    pub metrics: Vec<Metric>,
    /// Estimates that matched no target.
    pub ignored_estimates: usize,
}

fn finite_or_none(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn mean_found(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values
        .filter(|v| v.is_finite())
        .fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

fn stats(
    records: &[&EvalRecord],
    targets: &[&TargetScores],
    symmetric: &dyn Fn(u32) -> bool,
    ev: &Evaluation,
) -> Stats {
    let has = |m| ev.config.metrics.contains(&m);
    let add: Vec<f64> = records.iter().map(|r| r.add_m).collect();
    let adi: Vec<f64> = records.iter().map(|r| r.adi_m).collect();
    let ad_available = records.iter().all(|r| {
        if symmetric(r.obj_id) {
            has(Metric::Adi)
        } else {
            has(Metric::Add)
        }
    });
    let ad: Vec<f64> = records
        .iter()
        .map(|r| {
            if symmetric(r.obj_id) {
                r.adi_m
            } else {
                r.add_m
            }
        })
        .collect();
    let found = |v: &Vec<f64>| {
        mean_found(
            records
                .iter()
                .zip(v)
                .filter(|(r, _)| r.gt_index.is_some())
                .map(|(_, x)| *x),
        )
    };
    let auc = |v: &Vec<f64>| finite_or_none(metrics::vocap_auc(v) * PERCENT);
    let total: u64 = targets.iter().map(|t| u64::from(t.inst_count)).sum();
    let recall = |matches: &dyn Fn(&TargetScores) -> u32| -> Option<f64> {
        (total > 0).then(|| {
            targets.iter().map(|t| u64::from(matches(t))).sum::<u64>() as f64 / total as f64
                * PERCENT
        })
    };
    let mean_recall = |pick: &dyn Fn(&TargetScores, usize) -> u32| -> Option<f64> {
        let per: Option<Vec<f64>> = (0..BOP_THRESHOLD_COUNT)
            .map(|i| recall(&|t| pick(t, i)))
            .collect();
        per.map(|p| p.iter().sum::<f64>() / p.len() as f64)
    };
    Stats {
        count: records.len(),
        missed: targets.iter().map(|t| t.missed as usize).sum(),
        add_mean_m: if has(Metric::Add) { found(&add) } else { None },
        adi_mean_m: if has(Metric::Adi) { found(&adi) } else { None },
        add_auc: if has(Metric::Add) { auc(&add) } else { None },
        adi_auc: if has(Metric::Adi) { auc(&adi) } else { None },
        ad_auc: if ad_available { auc(&ad) } else { None },
        adi_lt_2cm: if has(Metric::Adi) {
            finite_or_none(metrics::rate_below(&adi, YCB_2CM_M) * PERCENT)
        } else {
            None
        },
        ad_lt_2cm: if ad_available {
            finite_or_none(metrics::rate_below(&ad, YCB_2CM_M) * PERCENT)
        } else {
            None
        },
        ad_lt_01d: if ad_available {
            recall(&|t| t.ad_matches)
        } else {
            None
        },
        mssd_recall: if has(Metric::Mssd) {
            mean_recall(&|t, i| t.mssd_matches[i])
        } else {
            None
        },
        mspd_recall: if has(Metric::Mspd) {
            mean_recall(&|t, i| t.mspd_matches[i])
        } else {
            None
        },
    }
}

impl Report {
    /// Builds the per-object and pooled statistics of an evaluation.
    pub fn from_evaluation(ev: &Evaluation) -> Self {
        let symmetric = |id: u32| ev.objects.get(&id).is_some_and(|o| o.symmetric);
        let all_records: Vec<&EvalRecord> = ev.records.iter().collect();
        let all_targets: Vec<&TargetScores> = ev.targets.iter().collect();
        let overall = stats(&all_records, &all_targets, &symmetric, ev);
        let objects = ev
            .objects
            .keys()
            .map(|&id| {
                let recs: Vec<&EvalRecord> = ev.records.iter().filter(|r| r.obj_id == id).collect();
                let tars: Vec<&TargetScores> =
                    ev.targets.iter().filter(|t| t.obj_id == id).collect();
                (id, stats(&recs, &tars, &symmetric, ev))
            })
            .collect();
        let object_names = ev
            .objects
            .iter()
            .map(|(&id, o)| (id, (o.name.clone(), o.symmetric)))
            .collect();
        Self {
            adi_direction: ev.config.adi_direction.as_str(),
            overall,
            objects,
            object_names,
            metrics: ev.config.metrics.iter().copied().collect(),
            ignored_estimates: ev.ignored_estimates,
        }
    }

    /// The `report.json` document: `{"adi_direction", "overall", "objects": {"<id>": STATS}}`
    /// plus descriptive extras (`metrics`, per-object `name` and `ad_metric`).
    pub fn to_json(&self) -> Value {
        let stats_json = |s: &Stats| serde_json::to_value(s).unwrap_or(Value::Null);
        let mut objects = Map::new();
        for (id, s) in &self.objects {
            let mut v = stats_json(s);
            if let (Value::Object(m), Some((name, sym))) = (&mut v, self.object_names.get(id)) {
                m.insert("name".into(), json!(name));
                m.insert("ad_metric".into(), json!(if *sym { "adi" } else { "add" }));
            }
            objects.insert(id.to_string(), v);
        }
        json!({
            "adi_direction": self.adi_direction,
            "overall": stats_json(&self.overall),
            "objects": Value::Object(objects),
            "metrics": self.metrics,
            "ignored_estimates": self.ignored_estimates,
            "units": {
                "distances": "metres",
                "auc_rates_recalls": "percent",
                "auc_rule": "YCB-Video toolbox VOCap, max 0.1 m, all objects pooled",
            },
        })
    }

    /// The Markdown table: one row per object plus the pooled row.
    pub fn to_markdown(&self) -> String {
        let fmt = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |x| format!("{x:.1}"));
        let fmt_mm =
            |v: Option<f64>| v.map_or_else(|| "–".to_string(), |x| format!("{:.1}", x * 1e3));
        let mut s = String::new();
        let _ = writeln!(s, "# Pose evaluation\n");
        let _ = writeln!(
            s,
            "ADD-S nearest neighbours: {} ({}). AUCs are the YCB-Video toolbox VOCap rule \
             (0–10 cm); the ALL row pools every instance. `*` marks objects whose ADD(-S) is \
             ADD-S. Misses count as infinite distance.\n",
            self.adi_direction,
            if self.adi_direction == "gt_to_est" {
                "GT → estimate, as bop_toolkit and the YCB toolbox"
            } else {
                "estimate → GT, as DenseFusion's eval_linemod.py"
            }
        );
        let _ = writeln!(
            s,
            "| object | count | missed | ADD(-S) AUC | ADD(-S) <2cm | ADD-S AUC | ADD-S <2cm | \
             ADD AUC | ADD(-S) <0.1d | MSSD | MSPD | mean ADD-S (mm) | mean ADD (mm) |"
        );
        let _ = writeln!(
            s,
            "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
        );
        let mut row = |name: String, st: &Stats| {
            let _ = writeln!(
                s,
                "| {name} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                st.count,
                st.missed,
                fmt(st.ad_auc),
                fmt(st.ad_lt_2cm),
                fmt(st.adi_auc),
                fmt(st.adi_lt_2cm),
                fmt(st.add_auc),
                fmt(st.ad_lt_01d),
                fmt(st.mssd_recall),
                fmt(st.mspd_recall),
                fmt_mm(st.adi_mean_m),
                fmt_mm(st.add_mean_m),
            );
        };
        for (id, st) in &self.objects {
            let (name, sym) = self.object_names.get(id).cloned().unwrap_or_default();
            row(format!("{id} {name}{}", if sym { "*" } else { "" }), st);
        }
        row("**ALL**".to_string(), &self.overall);
        s
    }
}

fn records_csv(records: &[EvalRecord]) -> String {
    let mut s = String::from("scene_id,im_id,obj_id,gt_index,score,add_m,adi_m,mssd_m,mspd_px\n");
    let num = |v: f64| {
        if v.is_nan() {
            String::new()
        } else {
            format!("{v}")
        }
    };
    for r in records {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{}",
            r.scene_id,
            r.im_id,
            r.obj_id,
            r.gt_index.map(|g| g.to_string()).unwrap_or_default(),
            r.score.map(num).unwrap_or_default(),
            num(r.add_m),
            num(r.adi_m),
            num(r.mssd_m),
            num(r.mspd_px)
        );
    }
    s
}

/// Writes `report.json`, `report.md`, `records.csv` and the curves PNG into `dir`, each
/// atomically, and returns the report and where the files are.
pub fn write_report(ev: &Evaluation, dir: &Path) -> Result<(Report, ReportPaths)> {
    let report = Report::from_evaluation(ev);
    let paths = ReportPaths::in_dir(dir);
    let json = serde_json::to_string_pretty(&report.to_json())
        .map_err(|e| DataError::invalid(&paths.json, "report", e.to_string()))?;
    write_atomic(&paths.json, json.as_bytes())?;
    write_atomic(&paths.markdown, report.to_markdown().as_bytes())?;
    write_atomic(&paths.records_csv, records_csv(&ev.records).as_bytes())?;
    super::write_accuracy_curves(ev, &paths.curves_png)?;
    Ok((report, paths))
}
