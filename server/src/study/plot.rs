//! The study's plots: per receiver set and error metric, one log–log panel per environment of
//! error against terms kept, a line per Haar weighting and one for SH (SVG, drawn with plotters).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Result};
use plotters::prelude::*;

use super::{Basis, SetResult, Study};

/// Which error a plot shows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Metric {
    /// Relative L2.
    L2,
    /// Relative gradient (H1).
    H1,
}

impl Metric {
    /// Both.
    pub const ALL: [Metric; 2] = [Metric::L2, Metric::H1];

    /// File-name part.
    pub fn slug(self) -> &'static str {
        match self {
            Metric::L2 => "l2",
            Metric::H1 => "h1",
        }
    }

    /// Axis label.
    pub fn label(self) -> &'static str {
        match self {
            Metric::L2 => "relative L2 error",
            Metric::H1 => "relative gradient (H1) error",
        }
    }
}

/// The plot's file name within the report's folder.
pub fn file_name(set: &SetResult, metric: Metric) -> String {
    format!("{}-{}.svg", set.slug, metric.slug())
}

/// Errors are drawn no lower than this (Haar with every term is exact).
const FLOOR: f64 = 1e-5;

fn colour(basis: Basis) -> RGBColor {
    match basis {
        Basis::Haar(protocol::Weighting::Magnitude) => RGBColor(31, 119, 180),
        Basis::Haar(protocol::Weighting::Area) => RGBColor(44, 160, 44),
        Basis::Haar(protocol::Weighting::Transport) => RGBColor(214, 39, 40),
        Basis::Sh => RGBColor(0, 0, 0),
    }
}

/// Writes `set`'s plot of `metric` into `dir`.
pub fn write(dir: &Path, study: &Study, set: &SetResult, metric: Metric) -> Result<PathBuf> {
    let path = dir.join(file_name(set, metric));
    let envs = &study.environments;
    let cols = 3usize;
    let rows = envs.len().div_ceil(cols);
    let size = (1080u32, 60 + 330 * rows as u32);
    let fail = |e: &dyn std::fmt::Display| anyhow!("plotting {}: {e}", path.display());
    {
        let root = SVGBackend::new(&path, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| fail(&e))?;
        let root = root
            .titled(
                &format!("{}: {} against terms kept", set.title, metric.label()),
                ("sans-serif", 18),
            )
            .map_err(|e| fail(&e))?;
        let panels = root.split_evenly((rows, cols));
        let all_terms = study
            .layout
            .texel_count()
            .max(protocol::sh::terms(protocol::sh::MAX_ORDER)) as f64;
        for (e, panel) in panels.iter().enumerate().take(envs.len()) {
            let curves = &set.curves[e];
            let values = |c: &super::Curve| match metric {
                Metric::L2 => c.l2.clone(),
                Metric::H1 => c.h1.clone(),
            };
            let positive: Vec<f64> = curves
                .iter()
                .flat_map(values)
                .filter(|&v| v > 0.0 && v.is_finite())
                .collect();
            let low = positive
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min)
                .max(FLOOR);
            let high = positive.iter().copied().fold(0.0, f64::max).max(low * 10.0);
            let mut chart = ChartBuilder::on(panel)
                .caption(
                    format!(
                        "{} (half its power on {:.2}% of the sphere)",
                        envs[e].name,
                        envs[e].half_power * 100.0
                    ),
                    ("sans-serif", 14),
                )
                .margin(8)
                .x_label_area_size(32)
                .y_label_area_size(48)
                .build_cartesian_2d(
                    (1f64..all_terms).log_scale(),
                    (low * 0.8..high * 1.25).log_scale(),
                )
                .map_err(|e| fail(&e))?;
            chart
                .configure_mesh()
                .x_desc("terms")
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_desc(metric.label())
                .label_style(("sans-serif", 11))
                .draw()
                .map_err(|e| fail(&e))?;
            for curve in curves {
                let c = colour(curve.basis);
                let points: Vec<(f64, f64)> = curve
                    .terms
                    .iter()
                    .zip(values(curve))
                    .map(|(&n, v)| (n as f64, v.max(low * 0.8)))
                    .collect();
                chart
                    .draw_series(LineSeries::new(points.clone(), c.stroke_width(2)))
                    .map_err(|e| fail(&e))?
                    .label(curve.basis.label())
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2))
                    });
                chart
                    .draw_series(points.into_iter().map(|p| Circle::new(p, 2, c.filled())))
                    .map_err(|e| fail(&e))?;
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerLeft)
                .label_font(("sans-serif", 10))
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK.mix(0.3))
                .draw()
                .map_err(|e| fail(&e))?;
        }
        root.present().map_err(|e| fail(&e))?;
    }
    Ok(path)
}
