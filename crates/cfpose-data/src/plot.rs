//! Line charts as PNG (accuracy curves, training curves), drawn with plotters into memory and
//! written atomically. Text uses the DejaVu Sans font embedded in the binary, so charts render
//! the same on a headless machine with no system fonts.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::io::write_atomic;
use crate::{DataError, Result};

/// The embedded font (`assets/fonts/DejaVuSans.ttf`, licence beside it).
static DEJAVU_SANS: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");
/// The family name charts ask for.
pub(crate) const FONT_FAMILY: &str = "sans-serif";
/// Chart size in pixels.
pub const CHART_SIZE_PX: (u32, u32) = (900, 600);

static REGISTER: Once = Once::new();

/// Registers the embedded font with plotters once (charts and overlay labels).
pub(crate) fn register_font() {
    REGISTER.call_once(|| {
        if plotters::style::register_font(FONT_FAMILY, FontStyle::Normal, DEJAVU_SANS).is_err() {
            tracing::warn!("embedded font failed to load; charts and labels will have no text");
        }
    });
}

/// One named polyline.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// Axis labels and ranges of a chart.
#[derive(Debug, Clone, PartialEq)]
pub struct ChartSpec {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub x_range: (f64, f64),
    pub y_range: (f64, f64),
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

fn draw_err(path: &Path, e: impl std::fmt::Display) -> DataError {
    DataError::invalid(path, "chart", format!("drawing failed: {e}"))
}

/// One group of bars (e.g. a fusion variant) with one value per category.
#[derive(Debug, Clone, PartialEq)]
pub struct BarGroup {
    pub name: String,
    pub values: Vec<f64>,
    /// An interval `(lo, hi)` per value, drawn as a whisker over its bar (e.g. a 95 %
    /// bootstrap interval); `None` draws none.
    pub intervals: Option<Vec<(f64, f64)>>,
}

/// Draws grouped bars: one cluster per `categories` entry, one bar per group in it (coloured
/// by group, with a legend), values on the y axis from 0 to `y_max`; writes the PNG to `path`.
/// Non-finite values draw no bar.
pub fn write_bar_chart(
    path: &Path,
    title: &str,
    y_label: &str,
    categories: &[String],
    groups: &[BarGroup],
    y_max: f64,
) -> Result<()> {
    if groups.iter().any(|g| {
        g.values.len() != categories.len()
            || g.intervals
                .as_ref()
                .is_some_and(|i| i.len() != categories.len())
    }) {
        return Err(DataError::invalid(
            path,
            "chart",
            "every bar group needs one value (and one interval, when it has them) per category",
        ));
    }
    register_font();
    let (w, h) = CHART_SIZE_PX;
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        let n = categories.len().max(1) as f64;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT_FAMILY, 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..n, 0.0..y_max.max(1e-9))
            .map_err(|e| draw_err(path, e))?;
        // Category names are drawn under each cluster's centre below: the mesh's own x
        // labels sit at round tick values, which skipped every other category.
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc(y_label)
            .label_style((FONT_FAMILY, 15))
            .draw()
            .map_err(|e| draw_err(path, e))?;
        let k = groups.len().max(1) as f64;
        let width = 0.8 / k;
        for (gi, g) in groups.iter().enumerate() {
            let color = PALETTE[gi % PALETTE.len()];
            let bars: Vec<_> = g
                .values
                .iter()
                .enumerate()
                .filter(|(_, v)| v.is_finite())
                .map(|(ci, &v)| {
                    let x0 = ci as f64 + 0.1 + gi as f64 * width;
                    Rectangle::new(
                        [(x0, 0.0), (x0 + width * 0.9, v.min(y_max))],
                        color.filled(),
                    )
                })
                .collect();
            chart
                .draw_series(bars)
                .map_err(|e| draw_err(path, e))?
                .label(&g.name)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 15, y + 5)], color.filled())
                });
            if let Some(intervals) = &g.intervals {
                let whiskers = intervals
                    .iter()
                    .enumerate()
                    .filter(|(_, (lo, hi))| lo.is_finite() && hi.is_finite())
                    .flat_map(|(ci, &(lo, hi))| {
                        let x0 = ci as f64 + 0.1 + gi as f64 * width;
                        let (mid, cap) = (x0 + width * 0.45, width * 0.2);
                        let (lo, hi) = (lo.clamp(0.0, y_max), hi.clamp(0.0, y_max));
                        [
                            vec![(mid, lo), (mid, hi)],
                            vec![(mid - cap, lo), (mid + cap, lo)],
                            vec![(mid - cap, hi), (mid + cap, hi)],
                        ]
                    })
                    .map(|pts| PathElement::new(pts, BLACK.stroke_width(2)));
                chart.draw_series(whiskers).map_err(|e| draw_err(path, e))?;
            }
        }
        for (ci, name) in categories.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(ci as f64 + 0.5, 0.0));
            root.draw(&Text::new(
                name.clone(),
                (px, py + 8),
                TextStyle::from((FONT_FAMILY, 15).into_font())
                    .pos(Pos::new(HPos::Center, VPos::Top)),
            ))
            .map_err(|e| draw_err(path, e))?;
        }
        if !groups.is_empty() {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font((FONT_FAMILY, 15))
                .position(SeriesLabelPosition::UpperRight)
                .draw()
                .map_err(|e| draw_err(path, e))?;
        }
        root.present().map_err(|e| draw_err(path, e))?;
    }
    write_png_rgb8(path, w, h, &buf)
}

/// Draws `series` as lines with a legend and writes the PNG to `path`.
pub fn write_line_chart(path: &Path, spec: &ChartSpec, series: &[Series]) -> Result<()> {
    register_font();
    let (w, h) = CHART_SIZE_PX;
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(&spec.title, (FONT_FAMILY, 24))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(
                spec.x_range.0..spec.x_range.1,
                spec.y_range.0..spec.y_range.1,
            )
            .map_err(|e| draw_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc(&spec.x_label)
            .y_desc(&spec.y_label)
            .label_style((FONT_FAMILY, 15))
            .draw()
            .map_err(|e| draw_err(path, e))?;
        for (i, s) in series.iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            chart
                .draw_series(LineSeries::new(
                    s.points.iter().copied(),
                    color.stroke_width(2),
                ))
                .map_err(|e| draw_err(path, e))?
                .label(&s.name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        if !series.is_empty() {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font((FONT_FAMILY, 15))
                .position(SeriesLabelPosition::LowerRight)
                .draw()
                .map_err(|e| draw_err(path, e))?;
        }
        root.present().map_err(|e| draw_err(path, e))?;
    }
    write_png_rgb8(path, w, h, &buf)
}

/// Encodes an RGB8 buffer as PNG and writes it atomically.
pub fn write_png_rgb8(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().map_err(|e| DataError::Image {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        writer.write_image_data(rgb).map_err(|e| DataError::Image {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    }
    write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chart_is_a_png_with_drawn_pixels() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let spec = ChartSpec {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            x_range: (0.0, 1.0),
            y_range: (0.0, 1.0),
        };
        let s = Series {
            name: "diag".into(),
            points: vec![(0.0, 0.0), (1.0, 1.0)],
        };
        write_line_chart(&path, &spec, &[s]).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), CHART_SIZE_PX);
        // The series colour appears somewhere (the line was drawn, not just the background).
        assert!(img.pixels().any(|p| p.0 == [31, 119, 180]));
        // Text was rendered: dark pixels outside the plot frame lines exist in the title band.
        let dark_in_title = (0..CHART_SIZE_PX.0)
            .flat_map(|x| (0..30).map(move |y| (x, y)))
            .any(|(x, y)| img.get_pixel(x, y).0[0] < 100);
        assert!(dark_in_title);
    }

    #[test]
    fn bar_heights_follow_the_values() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("b.png");
        let cats = vec!["a".to_string(), "b".to_string()];
        let groups = vec![
            BarGroup {
                name: "low".into(),
                values: vec![10.0, f64::NAN],
                intervals: None,
            },
            BarGroup {
                name: "high".into(),
                values: vec![90.0, 50.0],
                intervals: None,
            },
        ];
        write_bar_chart(&path, "t", "y", &cats, &groups, 100.0).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        // Top rows of each group's colour in the first cluster (the left half, away from the
        // legend at the upper right): the 90 bar reaches far higher than the 10 bar.
        let top = |c: [u8; 3]| {
            (0..CHART_SIZE_PX.1)
                .find(|&y| (0..CHART_SIZE_PX.0 / 2).any(|x| img.get_pixel(x, y).0 == c))
        };
        let (low, high) = (top([31, 119, 180]).unwrap(), top([255, 127, 14]).unwrap());
        assert!(high + 200 < low, "top rows: high {high}, low {low}");
        let bad = vec![BarGroup {
            name: "x".into(),
            values: vec![1.0],
            intervals: None,
        }];
        assert!(write_bar_chart(&path, "t", "y", &cats, &bad, 1.0).is_err());
        let bad = vec![BarGroup {
            name: "x".into(),
            values: vec![1.0, 2.0],
            intervals: Some(vec![(0.0, 1.0)]),
        }];
        assert!(write_bar_chart(&path, "t", "y", &cats, &bad, 1.0).is_err());
    }

    #[test]
    fn intervals_draw_whiskers_above_the_bar() {
        let dir = tempfile::tempdir().unwrap();
        let cats = vec!["a".to_string()];
        // Dark pixels in the bar's middle column above its top: the whisker up to 90.
        let dark_above = |intervals: Option<Vec<(f64, f64)>>| {
            let path = dir.path().join("w.png");
            let groups = vec![BarGroup {
                name: "g".into(),
                values: vec![50.0],
                intervals,
            }];
            write_bar_chart(&path, "t", "y", &cats, &groups, 100.0).unwrap();
            let img = image::open(&path).unwrap().to_rgb8();
            let blue = [31, 119, 180];
            // The bar's columns, read in the lower part of the chart (away from the legend).
            let cols: Vec<u32> = (0..CHART_SIZE_PX.0)
                .filter(|&x| img.get_pixel(x, CHART_SIZE_PX.1 * 3 / 4).0 == blue)
                .collect();
            let mid = cols[cols.len() / 2];
            let top = (0..CHART_SIZE_PX.1)
                .find(|&y| img.get_pixel(mid, y).0 == blue)
                .unwrap();
            (0..top)
                .filter(|&y| img.get_pixel(mid, y).0.iter().all(|&c| c < 60))
                .count()
        };
        let (with, without) = (dark_above(Some(vec![(30.0, 90.0)])), dark_above(None));
        assert!(with > 50, "whisker pixels: {with}");
        assert!(without < 5, "no interval, dark pixels: {without}");
    }
}
