//! SVG plots (plotters, SVG backend): a skill's demonstration against its learned rollout per
//! arm (as the paper's Fig. 10), and generic line charts for reports.

use dqdmp_dq::Udq;
use plotters::prelude::*;

/// Why a plot could not be drawn (the SVG backend refused a drawing operation).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("plot: {0}")]
pub struct PlotError(pub String);

/// One arm's curves.
#[derive(Debug, Clone, Default)]
pub struct ArmSeries {
    /// Arm name.
    pub arm: String,
    /// Demonstration (t from 0, pose).
    pub demo: Vec<(f64, Udq)>,
    /// Learned rollout (t, pose).
    pub learned: Vec<(f64, Udq)>,
}

/// One line of a chart.
#[derive(Debug, Clone)]
pub struct Line {
    /// Legend label.
    pub label: String,
    /// Points.
    pub points: Vec<(f64, f64)>,
    /// Colour index into the palette.
    pub color: usize,
    /// Dashed (a reference) or solid.
    pub dashed: bool,
}

/// A chart panel.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Caption.
    pub title: String,
    /// y axis label.
    pub y_label: String,
    /// Lines.
    pub lines: Vec<Line>,
}

fn color(i: usize) -> RGBColor {
    const P: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(23, 190, 207),
    ];
    P[i % P.len()]
}

fn bounds(lines: &[Line]) -> (f64, f64, f64, f64) {
    let mut b = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for (x, y) in lines.iter().flat_map(|l| l.points.iter()) {
        if x.is_finite() && y.is_finite() {
            b = (b.0.min(*x), b.1.max(*x), b.2.min(*y), b.3.max(*y));
        }
    }
    if !b.0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    if b.1 - b.0 < 1e-12 {
        b.1 = b.0 + 1.0;
    }
    let pad = ((b.3 - b.2) * 0.05).max(1e-9);
    (b.0, b.1, b.2 - pad, b.3 + pad)
}

/// Down-samples a polyline to at most `max` points (SVG size stays reasonable for 1 kHz data).
fn thin(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    if points.len() <= max {
        return points.to_vec();
    }
    let step = points.len().div_ceil(max);
    let mut v: Vec<(f64, f64)> = points.iter().step_by(step).copied().collect();
    if let Some(l) = points.last()
        && v.last() != Some(l)
    {
        v.push(*l);
    }
    v
}

/// Panels stacked in a grid of `cols` columns, `x_label` on every x axis; returns the SVG.
pub fn panels(
    title: &str,
    x_label: &str,
    panels: &[Panel],
    cols: usize,
) -> Result<String, PlotError> {
    let cols = cols.max(1);
    let rows = panels.len().div_ceil(cols).max(1);
    let (w, h) = (520 * cols as u32, 300 * rows as u32 + 40);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        let e = |e: DrawingAreaErrorKind<_>| PlotError(e.to_string());
        root.fill(&WHITE).map_err(e)?;
        let root = root.titled(title, ("sans-serif", 20)).map_err(e)?;
        let areas = root.split_evenly((rows, cols));
        for (p, area) in panels.iter().zip(areas.iter()) {
            let (x0, x1, y0, y1) = bounds(&p.lines);
            let mut chart = ChartBuilder::on(area)
                .caption(&p.title, ("sans-serif", 15))
                .margin(8)
                .x_label_area_size(32)
                .y_label_area_size(60)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(e)?;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .y_desc(&p.y_label)
                .light_line_style(WHITE.mix(0.0))
                .draw()
                .map_err(e)?;
            for l in &p.lines {
                let c = color(l.color);
                let pts = thin(&l.points, 1500);
                if l.dashed {
                    chart
                        .draw_series(DashedLineSeries::new(pts, 6, 4, c.stroke_width(1)))
                        .map_err(e)?
                        .label(&l.label)
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(1))
                        });
                } else {
                    chart
                        .draw_series(LineSeries::new(pts, c.stroke_width(2)))
                        .map_err(e)?
                        .label(&l.label)
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2))
                        });
                }
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK.mix(0.3))
                .label_font(("sans-serif", 11))
                .draw()
                .map_err(e)?;
        }
        root.present().map_err(e)?;
    }
    Ok(svg)
}

/// Demonstration (dashed) against learned rollout (solid), per arm: position and orientation
/// (unit quaternion components, sign kept continuous).
pub fn demo_vs_learned(title: &str, arms: &[ArmSeries]) -> Result<String, PlotError> {
    let mut ps = Vec::new();
    for a in arms {
        let mut pos = Vec::new();
        let mut rot = Vec::new();
        for (src, dashed, tag) in [(&a.demo, true, "demo"), (&a.learned, false, "learned")] {
            for (i, axis) in ["x", "y", "z"].iter().enumerate() {
                pos.push(Line {
                    label: format!("{axis} {tag}"),
                    points: src.iter().map(|(t, p)| (*t, p.translation()[i])).collect(),
                    color: i,
                    dashed,
                });
            }
            let mut prev: Option<dqdmp_dq::nalgebra::Quaternion<f64>> = None;
            let qs: Vec<(f64, [f64; 4])> = src
                .iter()
                .map(|(t, p)| {
                    let mut q = *p.real();
                    if let Some(r) = prev
                        && q.dot(&r) < 0.0
                    {
                        q = -q;
                    }
                    prev = Some(q);
                    (*t, [q.w, q.i, q.j, q.k])
                })
                .collect();
            for (i, c) in ["qw", "qx", "qy", "qz"].iter().enumerate() {
                rot.push(Line {
                    label: format!("{c} {tag}"),
                    points: qs.iter().map(|(t, q)| (*t, q[i])).collect(),
                    color: i + 3 * usize::from(i == 3),
                    dashed,
                });
            }
        }
        ps.push(Panel {
            title: format!("arm {}: position", a.arm),
            y_label: "m".into(),
            lines: pos,
        });
        ps.push(Panel {
            title: format!("arm {}: orientation", a.arm),
            y_label: "quaternion".into(),
            lines: rot,
        });
    }
    panels(title, "t [s]", &ps, 2)
}
