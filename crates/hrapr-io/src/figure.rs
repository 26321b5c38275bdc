//! Figures drawn with plotters, written as PNG and SVG files atomically.

use crate::FormatError;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// A figure that can be drawn on any plotters backend.
pub trait Figure {
    /// Pixel size.
    fn size(&self) -> (u32, u32);
    /// Draws the figure on `root` and presents it.
    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String>;
}

/// A drawing error as text (what [`Figure::draw`] returns).
pub fn draw_err<E: std::fmt::Display>(err: E) -> String {
    err.to_string()
}

/// Draws the chart's legend in the house style (translucent white box, black border, 14 px).
pub fn draw_legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<(), String>
where
    DB: DrawingBackend + 'a,
    CT: plotters::coord::CoordTranslate,
{
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(draw_err)
}

/// A top-down chart of the world's x–z plane (metres, labelled axes, mesh drawn) whose ranges
/// hold every point of `points` with a 5 % margin: the layout of the trajectory plots.
pub fn top_down_chart<'a, DB: DrawingBackend>(
    root: &'a DrawingArea<DB, Shift>,
    title: &str,
    title_size: u32,
    points: impl IntoIterator<Item = (f64, f64)>,
) -> Result<
    ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    String,
> {
    let (mut lo, mut hi) = (
        (f64::INFINITY, f64::INFINITY),
        (f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    for (x, z) in points {
        lo = (lo.0.min(x), lo.1.min(z));
        hi = (hi.0.max(x), hi.1.max(z));
    }
    if !lo.0.is_finite() {
        (lo, hi) = ((0.0, 0.0), (1.0, 1.0)); // nothing to show: a unit square
    }
    let pad = 0.05 * (hi.0 - lo.0).max(hi.1 - lo.1).max(1e-3);
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", title_size))
        .margin(12)
        .x_label_area_size(44)
        .y_label_area_size(56)
        .build_cartesian_2d((lo.0 - pad)..(hi.0 + pad), (lo.1 - pad)..(hi.1 + pad))
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .x_desc("x (m)")
        .y_desc("z (m)")
        .axis_desc_style(("sans-serif", 15))
        .draw()
        .map_err(draw_err)?;
    Ok(chart)
}

/// The figure as an SVG document (for embedding in HTML).
pub fn render_svg<F: Figure>(fig: &F) -> Result<String, String> {
    let mut text = String::new();
    fig.draw(SVGBackend::with_string(&mut text, fig.size()).into_drawing_area())?;
    Ok(text)
}

/// Writes `stem.png` and `stem.svg`; returns their paths.
pub fn save<F: Figure>(fig: &F, stem: &Path) -> Result<Vec<PathBuf>, FormatError> {
    let (w, h) = fig.size();
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    let plot_err = |p: &Path, m: String| FormatError::file(p, format!("drawing failed: {m}"));
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    fig.draw(BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area())
        .map_err(|m| plot_err(&png, m))?;
    let img = image::RgbImage::from_raw(w, h, rgb).expect("buffer has the image's size");
    let mut bytes = std::io::Cursor::new(Vec::new());
    img.write_to(&mut bytes, image::ImageFormat::Png)
        .map_err(|e| plot_err(&png, e.to_string()))?;
    crate::atomic::write_bytes_atomically(&png, bytes.get_ref())?;
    let text = render_svg(fig).map_err(|m| plot_err(&svg, m))?;
    crate::atomic::write_bytes_atomically(&svg, text)?;
    Ok(vec![png, svg])
}
