//! PNG plots of an evaluation (plotters' bitmap backend into a buffer, encoded with `png`;
//! text with the embedded DejaVu Sans through ab_glyph, so nothing depends on system fonts).

use super::truth::EvalError;
use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};
use std::path::Path;
use std::sync::Once;

/// DejaVu Sans (Bitstream Vera licence, `assets/fonts/DejaVuSans-LICENSE.txt`).
const FONT: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/assets/fonts/DejaVuSans.ttf"
));
const FONT_NAME: &str = "sans-serif";

fn ensure_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        if register_font(FONT_NAME, FontStyle::Normal, FONT).is_err() {
            tracing::warn!("the embedded plot font did not load; plots will lack labels");
        }
    });
}

/// One labelled series of `(x, y)` points.
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Points, in x order.
    pub points: &'a [(f64, f64)],
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

fn write_png(path: &Path, buf: &[u8], w: u32, h: u32) -> Result<(), EvalError> {
    let err = |m: String| EvalError::Output {
        path: path.to_path_buf(),
        message: m,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| err(e.to_string()))?;
    }
    let file = std::fs::File::create(path).map_err(|e| err(e.to_string()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut wr = enc.write_header().map_err(|e| err(e.to_string()))?;
    wr.write_image_data(buf).map_err(|e| err(e.to_string()))?;
    Ok(())
}

type DrawResult<T> = Result<T, Box<dyn std::error::Error>>;

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series<'_>],
    y_range: Option<(f64, f64)>,
) -> DrawResult<()>
where
    DB::ErrorType: 'static,
{
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for s in series {
        for &(x, y) in s
            .points
            .iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
        {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if let Some((a, b)) = y_range {
        (y0, y1) = (a, b);
    } else {
        y0 = y0.min(0.0);
        y1 = if y1 > y0 { y1 * 1.05 } else { y0 + 1.0 };
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT_NAME, 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(52)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style((FONT_NAME, 13))
        .axis_desc_style((FONT_NAME, 14))
        .draw()?;
    for (i, s) in series.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                s.points
                    .iter()
                    .copied()
                    .filter(|(x, y)| x.is_finite() && y.is_finite()),
                c.stroke_width(2),
            ))?
            .label(s.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
    }
    if series.len() > 1 || series.first().is_some_and(|s| !s.label.is_empty()) {
        chart
            .configure_series_labels()
            .label_font((FONT_NAME, 13))
            .background_style(WHITE.mix(0.6))
            .border_style(BLACK.mix(0.4))
            // CDFs (fixed 0..1 range) rise to the upper left: legend at the lower right; per-frame
            // series start at the left: legend at the upper right.
            .position(if y_range.is_some() {
                SeriesLabelPosition::LowerRight
            } else {
                SeriesLabelPosition::UpperRight
            })
            .draw()?;
    }
    Ok(())
}

/// One chart per panel, stacked vertically, written as a PNG of `width` × (`panel_height` ×
/// panels). Each panel: (title, x label, y label, series, fixed y range).
pub type Panel<'a> = (
    &'a str,
    &'a str,
    &'a str,
    Vec<Series<'a>>,
    Option<(f64, f64)>,
);

/// Writes stacked line charts to `path` (PNG).
pub fn line_charts_png(
    path: &Path,
    panels: &[Panel<'_>],
    width: u32,
    panel_height: u32,
) -> Result<(), EvalError> {
    ensure_font();
    let n = panels.len().max(1) as u32;
    let (w, h) = (width, panel_height * n);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let draw = || -> DrawResult<()> {
            root.fill(&WHITE)?;
            let areas = root.split_evenly((n as usize, 1));
            for (area, (title, xl, yl, series, yr)) in areas.iter().zip(panels) {
                draw_panel(area, title, xl, yl, series, *yr)?;
            }
            root.present()?;
            Ok(())
        };
        draw().map_err(|e| EvalError::Output {
            path: path.to_path_buf(),
            message: format!("drawing the plot: {e}"),
        })?;
    }
    write_png(path, &buf, w, h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png_with_text() {
        let dir = std::env::temp_dir().join(format!("ds-plot-{}", std::process::id()));
        let p = dir.join("cdf.png");
        let pts: Vec<(f64, f64)> = (0..=20)
            .map(|i| (i as f64, (i as f64 / 20.0).sqrt()))
            .collect();
        line_charts_png(
            &p,
            &[(
                "error CDF",
                "error (cm)",
                "fraction",
                vec![Series {
                    label: "warm",
                    points: &pts,
                }],
                Some((0.0, 1.0)),
            )],
            640,
            400,
        )
        .unwrap();
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut r = dec.read_info().unwrap();
        let mut img = vec![0; r.output_buffer_size()];
        let info = r.next_frame(&mut img).unwrap();
        assert_eq!((info.width, info.height), (640, 400));
        // Not blank: lines and text drew dark pixels.
        let dark = img.chunks(3).filter(|c| c.iter().all(|&x| x < 100)).count();
        assert!(dark > 500, "{dark} dark pixels");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
