//! The accuracy-vs-threshold curves of an evaluation (the YCB-Video toolbox's plot): the
//! fraction of instances with ADD / ADD-S below each threshold from 0 to 10 cm, pooled.

use std::path::Path;

use cfpose_geom::metrics::AUC_MAX_DISTANCE_M;

use super::{Evaluation, Metric};
use crate::Result;
use crate::plot::{ChartSpec, Series, write_line_chart};

/// Points per curve.
const CURVE_STEPS: usize = 200;
/// Centimetres per metre, for the x axis.
const CM_PER_M: f64 = 100.0;

/// The empirical CDF of `values` (misses count in the denominator) at `CURVE_STEPS + 1`
/// thresholds in [0, 0.1 m], as (cm, percent).
fn accuracy_curve(values: &[f64]) -> Vec<(f64, f64)> {
    let n = values.len().max(1) as f64;
    let mut sorted: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    (0..=CURVE_STEPS)
        .map(|i| {
            let th = AUC_MAX_DISTANCE_M * i as f64 / CURVE_STEPS as f64;
            let below = sorted.partition_point(|v| *v <= th);
            (th * CM_PER_M, below as f64 / n * 100.0)
        })
        .collect()
}

/// Writes the pooled ADD and ADD-S accuracy curves (whichever were computed) to `path`.
pub fn write_accuracy_curves(ev: &Evaluation, path: &Path) -> Result<()> {
    let mut series = Vec::new();
    if ev.config.metrics.contains(&Metric::Adi) {
        let v: Vec<f64> = ev.records.iter().map(|r| r.adi_m).collect();
        series.push(Series {
            name: "ADD-S (all objects)".into(),
            points: accuracy_curve(&v),
        });
    }
    if ev.config.metrics.contains(&Metric::Add) {
        let v: Vec<f64> = ev.records.iter().map(|r| r.add_m).collect();
        series.push(Series {
            name: "ADD (all objects)".into(),
            points: accuracy_curve(&v),
        });
    }
    let spec = ChartSpec {
        title: format!("Accuracy vs threshold ({} instances)", ev.records.len()),
        x_label: "distance threshold (cm)".into(),
        y_label: "accuracy (%)".into(),
        x_range: (0.0, AUC_MAX_DISTANCE_M * CM_PER_M),
        y_range: (0.0, 100.0),
    };
    write_line_chart(path, &spec, &series)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curve_counts_misses_in_the_denominator() {
        let c = accuracy_curve(&[0.0, 0.05, f64::INFINITY, 0.2]);
        assert_eq!(c[0], (0.0, 25.0));
        assert_eq!(c.last().copied(), Some((10.0, 50.0)));
        // Monotone.
        assert!(c.windows(2).all(|w| w[0].1 <= w[1].1));
    }
}
