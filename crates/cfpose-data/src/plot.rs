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
}
