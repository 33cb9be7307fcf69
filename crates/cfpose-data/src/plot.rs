//! Line charts as PNG (accuracy curves, training curves), drawn with plotters into memory and
//! written atomically. Text uses the DejaVu Sans font embedded in the binary, so charts render
//! the same on a headless machine with no system fonts.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::FontStyle;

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
    if groups.iter().any(|g| g.values.len() != categories.len()) {
        return Err(DataError::invalid(
            path,
            "chart",
            "every bar group needs one value per category",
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
        let cats = categories.to_vec();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(categories.len().max(1))
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                cats.get(i).cloned().unwrap_or_default()
            })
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
            },
            BarGroup {
                name: "high".into(),
                values: vec![90.0, 50.0],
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
        }];
        assert!(write_bar_chart(&path, "t", "y", &cats, &bad, 1.0).is_err());
    }
}
