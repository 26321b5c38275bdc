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
    crate::atomic::write_atomically(&png, |out| out.write_all(bytes.get_ref()))?;
    let text = render_svg(fig).map_err(|m| plot_err(&svg, m))?;
    crate::atomic::write_atomically(&svg, |out| out.write_all(text.as_bytes()))?;
    Ok(vec![png, svg])
}
