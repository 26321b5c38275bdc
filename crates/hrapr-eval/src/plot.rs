//! Figures, drawn with plotters into PNG and SVG files written atomically.

use crate::iterations::GroupCurve;
use crate::sweep::SweepPoint;
use crate::uncertainty::CoveragePoint;
use plotters::coord::Shift;
use plotters::prelude::*;

use hrapr_io::figure::{draw_err as e, draw_legend};
pub use hrapr_io::figure::{save, Figure};

const T_COLOR: RGBColor = RGBColor(0x1f, 0x77, 0xb4);
const R_COLOR: RGBColor = RGBColor(0xd6, 0x27, 0x28);
const KEEP_COLOR: RGBColor = RGBColor(0x2c, 0xa0, 0x2c);

/// The γ sweep (paper Fig. 5): retained share and normalised mean errors against γ.
pub struct SweepFigure<'a> {
    /// Title, e.g. `DFNet · Fire`.
    pub title: String,
    /// The sweep.
    pub points: &'a [SweepPoint],
    /// The γ the tables use, drawn as a vertical marker.
    pub gamma: Option<f64>,
}

impl Figure for SweepFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (720, 480)
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(e)?;
        let ymax = self
            .points
            .iter()
            .flat_map(|p| [p.norm_mean_t, p.norm_mean_r])
            .flatten()
            .fold(1.0f64, f64::max)
            * 1.05;
        let mut chart = ChartBuilder::on(&root)
            .caption(&self.title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(48)
            .y_label_area_size(64)
            .build_cartesian_2d(0f64..1f64, 0f64..ymax)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("similarity threshold γ (keep predictions with S ≥ γ)")
            .y_desc("share / error ÷ unfiltered error")
            .axis_desc_style(("sans-serif", 16))
            .draw()
            .map_err(e)?;
        let line = |f: fn(&SweepPoint) -> Option<f64>| -> Vec<(f64, f64)> {
            self.points
                .iter()
                .filter_map(|p| f(p).map(|v| (p.gamma, v)))
                .collect()
        };
        let series = [
            (
                "retained share of predictions",
                KEEP_COLOR,
                line(|p| Some(p.retained)),
            ),
            (
                "mean translation error (normalised; lower is better)",
                T_COLOR,
                line(|p| p.norm_mean_t),
            ),
            (
                "mean rotation error (normalised; lower is better)",
                R_COLOR,
                line(|p| p.norm_mean_r),
            ),
        ];
        for (label, color, pts) in series {
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                .map_err(e)?
                .label(label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        if let Some(g) = self.gamma {
            chart
                .draw_series(LineSeries::new(vec![(g, 0.0), (g, ymax)], BLACK.mix(0.5)))
                .map_err(e)?
                .label(format!("γ used in the tables ({g})"))
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.5)));
        }
        draw_legend(&mut chart, SeriesLabelPosition::LowerLeft)?;
        root.present().map_err(e)
    }
}

/// Median error against refinement iterations for reliable (hs) and unreliable (ls) queries
/// (paper Fig. 4), translation and rotation side by side.
pub struct IterationsFigure<'a> {
    /// Title.
    pub title: String,
    /// The curves.
    pub curves: &'a [GroupCurve],
}

impl Figure for IterationsFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (960, 420)
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(e)?;
        let root = root.titled(&self.title, ("sans-serif", 22)).map_err(e)?;
        let panels = root.split_evenly((1, 2));
        let xmax = self
            .curves
            .iter()
            .flat_map(|c| c.steps.iter().copied())
            .max()
            .unwrap_or(50)
            .max(1) as f64;
        for (k, panel) in panels.iter().enumerate() {
            let (ydesc, get): (&str, fn(&GroupCurve) -> &[f64]) = if k == 0 {
                ("median translation error (m)", |c| &c.median_t_m)
            } else {
                ("median rotation error (°)", |c| &c.median_r_deg)
            };
            let ymax = self
                .curves
                .iter()
                .flat_map(|c| get(c).iter().copied())
                .fold(0.0, f64::max)
                .max(1e-6)
                * 1.1;
            let mut chart = ChartBuilder::on(panel)
                .margin(12)
                .x_label_area_size(44)
                .y_label_area_size(64)
                .build_cartesian_2d(0f64..xmax, 0f64..ymax)
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc("refinement iterations")
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_desc(ydesc)
                .axis_desc_style(("sans-serif", 15))
                .draw()
                .map_err(e)?;
            for c in self.curves {
                let (color, label) = if c.group == "hs" {
                    (T_COLOR, format!("reliable, S ≥ γ ({} queries)", c.count))
                } else {
                    (R_COLOR, format!("unreliable, S < γ ({} queries)", c.count))
                };
                let pts: Vec<(f64, f64)> = c
                    .steps
                    .iter()
                    .zip(get(c))
                    .map(|(s, v)| (*s as f64, *v))
                    .collect();
                chart
                    .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                    .map_err(e)?
                    .label(label)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
                chart
                    .draw_series(pts.iter().map(|p| Circle::new(*p, 4, color.filled())))
                    .map_err(e)?;
            }
            draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
        root.present().map_err(e)
    }
}

/// The risk–coverage curve of S: the median error of the queries with the highest scores
/// against the share of queries kept, translation and rotation side by side. A useful score
/// keeps the error low at small coverage and lets it rise towards the unfiltered median.
pub struct RiskCoverageFigure<'a> {
    /// Title.
    pub title: String,
    /// The curve, from the highest threshold to the lowest.
    pub points: &'a [CoveragePoint],
    /// The γ the tables use: its point is marked.
    pub gamma: Option<f64>,
}

impl Figure for RiskCoverageFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (960, 420)
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(e)?;
        let root = root.titled(&self.title, ("sans-serif", 22)).map_err(e)?;
        let panels = root.split_evenly((1, 2));
        for (k, panel) in panels.iter().enumerate() {
            let (ydesc, color, get): (&str, RGBColor, fn(&CoveragePoint) -> f64) = if k == 0 {
                ("median translation error of the kept (m)", T_COLOR, |p| {
                    p.median_t_m
                })
            } else {
                ("median rotation error of the kept (°)", R_COLOR, |p| {
                    p.median_r_deg
                })
            };
            let ymax = self.points.iter().map(get).fold(0.0, f64::max).max(1e-6) * 1.1;
            let mut chart = ChartBuilder::on(panel)
                .margin(12)
                .x_label_area_size(44)
                .y_label_area_size(64)
                .build_cartesian_2d(0f64..1f64, 0f64..ymax)
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc("share of queries kept (highest S first)")
                .y_desc(ydesc)
                .axis_desc_style(("sans-serif", 15))
                .draw()
                .map_err(e)?;
            let pts: Vec<(f64, f64)> = self.points.iter().map(|p| (p.coverage, get(p))).collect();
            chart
                .draw_series(LineSeries::new(pts, color.stroke_width(2)))
                .map_err(e)?
                .label("kept queries (S ≥ threshold)")
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
            if let Some(g) = self.gamma {
                // The γ point: the lowest threshold still ≥ γ.
                if let Some(p) = self.points.iter().rev().find(|p| p.threshold >= g) {
                    chart
                        .draw_series([Circle::new((p.coverage, get(p)), 5, BLACK.filled())])
                        .map_err(e)?
                        .label(format!("γ = {g}: {:.0} % kept", 100.0 * p.coverage))
                        .legend(|(x, y)| Circle::new((x + 10, y), 4, BLACK.filled()));
                }
            }
            draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
        }
        root.present().map_err(e)
    }
}

/// One query of a [`ScoreMapFigure`]: predicted (x, z), true (x, z), S.
pub type ScoredQuery = ((f64, f64), (f64, f64), f64);

/// A top-down view (x, z) of the training cameras and the test predictions, each prediction
/// coloured by its similarity score and joined to its ground truth by a thin line.
pub struct ScoreMapFigure<'a> {
    /// Title.
    pub title: String,
    /// Training camera positions (x, z).
    pub train: &'a [(f64, f64)],
    /// Per query: predicted (x, z), true (x, z), S.
    pub queries: &'a [ScoredQuery],
    /// γ, marked on the colour bar.
    pub gamma: f64,
}

/// Colour of a score: red (0) → yellow → green (1), with γ as the turn to green.
pub fn score_colour(s: f64, gamma: f64) -> RGBColor {
    let s = s.clamp(0.0, 1.0);
    if s >= gamma {
        RGBColor(0x1a, 0x98, 0x50)
    } else {
        let u = (s / gamma.max(1e-6)).clamp(0.0, 1.0);
        // red → orange → yellow
        RGBColor(0xd7, (0x30 as f64 + u * (0xc8 - 0x30) as f64) as u8, 0x27)
    }
}

impl Figure for ScoreMapFigure<'_> {
    fn size(&self) -> (u32, u32) {
        (720, 600)
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> Result<(), String> {
        root.fill(&WHITE).map_err(e)?;
        let pts = self
            .train
            .iter()
            .copied()
            .chain(self.queries.iter().flat_map(|q| [q.0, q.1]));
        let mut chart = hrapr_io::figure::top_down_chart(&root, &self.title, 18, pts)?;
        let grey = RGBColor(170, 170, 170);
        chart
            .draw_series(self.train.iter().map(|p| Circle::new(*p, 2, grey.filled())))
            .map_err(e)?
            .label(format!("training cameras ({})", self.train.len()))
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, grey.filled()));
        chart
            .draw_series(
                self.queries
                    .iter()
                    .map(|q| PathElement::new(vec![q.0, q.1], RGBColor(120, 120, 120).mix(0.5))),
            )
            .map_err(e)?
            .label("prediction → ground truth")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], RGBColor(120, 120, 120)));
        let g = self.gamma;
        let good = score_colour(1.0, g);
        let bad = score_colour(0.0, g);
        chart
            .draw_series(
                self.queries
                    .iter()
                    .filter(|q| q.2 >= g)
                    .map(|q| Circle::new(q.0, 4, score_colour(q.2, g).filled())),
            )
            .map_err(e)?
            .label(format!("prediction with S ≥ γ = {g} (reliable)"))
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, good.filled()));
        chart
            .draw_series(
                self.queries
                    .iter()
                    .filter(|q| q.2 < g)
                    .map(|q| Circle::new(q.0, 4, score_colour(q.2, g).filled())),
            )
            .map_err(e)?
            .label("prediction with S < γ (red: S = 0 … yellow: S near γ)")
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, bad.filled()));
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        root.present().map_err(e)
    }
}
