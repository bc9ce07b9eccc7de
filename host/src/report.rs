//! `report.html`: the figures of a plan and its cut, as one self-contained page (inline SVG drawn
//! with `plotters`, and the interactive 3D view of [`crate::report_scene`] with its viewer
//! inlined; no external files) that opens offline in any browser.
//!
//! Figures: the defect contour over the registered scan coloured by mean curvature; the
//! registration residual map (each scan point's distance to the CT surface); the predicted gap
//! along the contour; the toolpath in the robot base with its tool axes; after a cut, the
//! measured gap along the edge as a colour map and along the edge's length and the gap
//! histograms at the top and bottom faces; and a table of every figure. A refused plan's page
//! says why first and shows what was found (the scan, and the contour once extracted).
//! Every colour-mapped figure has a colour bar naming its quantity and unit.
//! Views of the CT frame look along the contour plane's normal (its centroid at the origin).

use nalgebra::{Point3, Vector3};
use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, ValueFormatter};
use plotters::prelude::*;

use crate::report_scene::{Scene, section};
use crate::report_view::{View, gap_scale, quantile, thinned};

/// Everything the report shows.
pub struct ReportInputs<'a> {
    /// Page title.
    pub title: &'a str,
    /// Why the plan was refused, for a refused plan (shown first).
    pub refused: Option<&'a str>,
    /// The scan, contour, toolpath and gaps in the CT frame: the 3D view, and the 2D maps
    /// (which look along the contour's plane normal).
    pub scene: Scene<'a>,
    /// Toolpath points and tool axes, robot base (empty for a refused plan).
    pub toolpath_base: &'a [(Point3<f64>, Vector3<f64>)],
    /// Measured gap along the true edge at the bottom face (empty before a cut), mm.
    pub gaps_bottom: &'a [(Point3<f64>, f64)],
    /// Every figure as (name, value) rows.
    pub table: &'a [(String, String)],
}

/// Blue (negative) through light grey (zero) to red (positive), saturating at `scale`.
fn diverging(value: f64, scale: f64) -> RGBColor {
    let t = (value / scale.max(1e-12)).clamp(-1.0, 1.0);
    let mix = |a: f64, b: f64, f: f64| (a + (b - a) * f).round() as u8;
    if t < 0.0 {
        RGBColor(
            mix(220.0, 30.0, -t),
            mix(220.0, 80.0, -t),
            mix(220.0, 200.0, -t),
        )
    } else {
        RGBColor(
            mix(220.0, 200.0, t),
            mix(220.0, 30.0, t),
            mix(220.0, 30.0, t),
        )
    }
}

/// Light to dark blue over `0..=scale`.
fn sequential(value: f64, scale: f64) -> RGBColor {
    let t = (value / scale.max(1e-12)).clamp(0.0, 1.0);
    let mix = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
    RGBColor(mix(235.0, 10.0), mix(235.0, 50.0), mix(240.0, 140.0))
}

/// A square range around the points, padded.
fn extent(points: &[(f64, f64)]) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in points {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        return (-1.0..1.0, -1.0..1.0);
    }
    let half = 0.55 * (x1 - x0).max(y1 - y0).max(1e-6);
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    (cx - half..cx + half, cy - half..cy + half)
}

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;
type Chart<'a, 'b, X, Y> = ChartContext<'a, SVGBackend<'b>, Cartesian2d<X, Y>>;

fn failed<E: std::fmt::Debug>(e: E) -> String {
    format!("drawing the report: {e:?}")
}

/// Draws one SVG figure of `size` with `draw`.
fn svg(size: (u32, u32), draw: impl FnOnce(&Area) -> Result<(), String>) -> Result<String, String> {
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, size).into_drawing_area();
        root.fill(&WHITE).map_err(failed)?;
        draw(&root)?;
        root.present().map_err(failed)?;
    }
    Ok(out)
}

/// A chart on `root` titled `caption` over `x` and `y`, with its grid and axis names drawn.
fn axes<'a, 'b, X, Y>(
    root: &'a Area<'b>,
    caption: &str,
    (x, x_desc): (X, &str),
    (y, y_desc): (Y, &str),
) -> Result<Chart<'a, 'b, X::CoordDescType, Y::CoordDescType>, String>
where
    X: AsRangedCoord,
    Y: AsRangedCoord,
    X::CoordDescType: ValueFormatter<X::Value>,
    Y::CoordDescType: ValueFormatter<Y::Value>,
{
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(52)
        .build_cartesian_2d(x, y)
        .map_err(failed)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .draw()
        .map_err(failed)?;
    Ok(chart)
}

/// The colour scale of a colour-mapped figure: the quantity, its unit, the range the colours
/// span, and the colour of a value.
struct ColourKey<'a> {
    quantity: &'a str,
    unit: &'a str,
    range: (f64, f64),
    colour: &'a dyn Fn(f64) -> RGBColor,
}

/// Draws `key` as a bar across `area` with its range's ends and the quantity with its unit.
fn draw_key(area: &Area, key: &ColourKey<'_>) -> Result<(), String> {
    let width = area.dim_in_pixel().0 as i32;
    let (x0, x1, y0, y1) = (52, width - 24, 6, 22);
    let steps = 120;
    let (low, high) = key.range;
    for k in 0..steps {
        let value = low + (high - low) * (f64::from(k) + 0.5) / f64::from(steps);
        let (a, b) = (x0 + (x1 - x0) * k / steps, x0 + (x1 - x0) * (k + 1) / steps);
        area.draw(&Rectangle::new(
            [(a, y0), (b + 1, y1)],
            (key.colour)(value).filled(),
        ))
        .map_err(failed)?;
    }
    let font = ("sans-serif", 13).into_font().color(&BLACK);
    let texts = [
        (format!("{low:.3}"), x0),
        (format!("{} ({})", key.quantity, key.unit), width / 2 - 90),
        (format!("{high:.3}"), x1 - 36),
    ];
    for (text, x) in texts {
        area.draw(&Text::new(text, (x, y1 + 6), font.clone()))
            .map_err(failed)?;
    }
    Ok(())
}

/// Scattered points coloured by `key`'s colours, with an optional polyline over them, in a
/// square view, the colour bar below it.
fn map_figure(
    caption: &str,
    points: &[((f64, f64), RGBColor)],
    line: &[(f64, f64)],
    axis_label: &str,
    key: &ColourKey<'_>,
) -> Result<String, String> {
    let all: Vec<(f64, f64)> = points
        .iter()
        .map(|(p, _)| *p)
        .chain(line.iter().copied())
        .collect();
    let (xs, ys) = extent(&all);
    svg((560, 610), |whole| {
        let (root, bar) = whole.split_vertically(560);
        draw_key(&bar, key)?;
        let root = &root;
        let mut chart = axes(
            root,
            caption,
            (xs, &format!("{axis_label} u (mm)")),
            (ys, &format!("{axis_label} v (mm)")),
        )?;
        chart
            .draw_series(points.iter().map(|(p, c)| Circle::new(*p, 2, c.filled())))
            .map_err(failed)?;
        if !line.is_empty() {
            let closed = line.iter().copied().chain(line.first().copied());
            chart
                .draw_series(LineSeries::new(closed, RED.stroke_width(2)))
                .map_err(failed)?;
        }
        Ok(())
    })
}

fn toolpath_figure(toolpath: &[(Point3<f64>, Vector3<f64>)]) -> Result<String, String> {
    let xy: Vec<(f64, f64)> = toolpath.iter().map(|(p, _)| (p.x, p.y)).collect();
    let (xs, ys) = extent(&xy);
    svg((560, 560), |root| {
        let mut chart = axes(
            root,
            "Toolpath and tool axes, robot base, from above",
            (xs, "base x (mm)"),
            (ys, "base y (mm)"),
        )?;
        chart
            .draw_series(LineSeries::new(xy.iter().copied(), BLUE.stroke_width(1)))
            .map_err(failed)?;
        // Every 25th tool axis, 8 mm of it, as seen from above.
        chart
            .draw_series(thinned(toolpath.len(), toolpath.len() / 25).map(|i| {
                let (p, a) = &toolpath[i];
                let q = p + 8.0 * a;
                PathElement::new(vec![(p.x, p.y), (q.x, q.y)], BLACK.stroke_width(1))
            }))
            .map_err(failed)?;
        Ok(())
    })
}

fn gap_profile_figure(
    top: &[(Point3<f64>, f64)],
    bottom: &[(Point3<f64>, f64)],
) -> Result<String, String> {
    let along = |gaps: &[(Point3<f64>, f64)]| -> Vec<(f64, f64)> {
        let mut s = 0.0;
        gaps.iter()
            .enumerate()
            .map(|(i, (p, g))| {
                if i > 0 {
                    s += (p - gaps[i - 1].0).norm();
                }
                (s, *g)
            })
            .collect()
    };
    let (t, b) = (along(top), along(bottom));
    let length = t.iter().chain(&b).map(|p| p.0).fold(1.0, f64::max);
    let low = t.iter().chain(&b).map(|p| p.1).fold(-0.1, f64::min);
    let high = t.iter().chain(&b).map(|p| p.1).fold(0.1, f64::max);
    svg((760, 320), |root| {
        let mut chart = axes(
            root,
            "Measured gap along the edge (negative: implant too large)",
            (0.0..length, "along the edge (mm)"),
            (low * 1.1..high * 1.1, "gap (mm)"),
        )?;
        chart
            .draw_series(LineSeries::new(t.iter().copied(), RED.stroke_width(2)))
            .map_err(failed)?
            .label("top face")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], RED));
        chart
            .draw_series(LineSeries::new(b.iter().copied(), BLUE.stroke_width(2)))
            .map_err(failed)?
            .label("bottom face")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], BLUE));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(failed)?;
        Ok(())
    })
}

fn histogram_figure(
    top: &[(Point3<f64>, f64)],
    bottom: &[(Point3<f64>, f64)],
) -> Result<String, String> {
    let values: Vec<f64> = top.iter().chain(bottom).map(|g| g.1).collect();
    let low = values.iter().copied().fold(0.0, f64::min);
    let high = values.iter().copied().fold(0.1, f64::max);
    let bins = 30;
    let width = (high - low) / bins as f64;
    let count = |gaps: &[(Point3<f64>, f64)]| -> Vec<usize> {
        let mut c = vec![0; bins];
        for (_, g) in gaps {
            let k = (((g - low) / width) as usize).min(bins - 1);
            c[k] += 1;
        }
        c
    };
    let (ct, cb) = (count(top), count(bottom));
    let most = ct.iter().chain(&cb).copied().max().unwrap_or(1).max(1);
    svg((760, 320), |root| {
        let mut chart = axes(
            root,
            "Gap histogram (top red, bottom blue)",
            (low..high, "gap (mm)"),
            (0usize..most + 1, "edge points"),
        )?;
        for (counts, colour, shift) in [(&ct, RED, 0.0), (&cb, BLUE, 0.5)] {
            chart
                .draw_series(counts.iter().enumerate().map(|(k, &n)| {
                    let x0 = low + (k as f64 + shift * 0.5) * width;
                    Rectangle::new([(x0, 0), (x0 + 0.5 * width, n)], colour.mix(0.7).filled())
                }))
                .map_err(failed)?;
        }
        Ok(())
    })
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// The report page.
pub fn html(r: &ReportInputs<'_>) -> Result<String, String> {
    let s = &r.scene;
    let view = View::of(s.framed());
    let keep: Vec<usize> = thinned(s.scan.len(), 6_000).collect();
    let curvature_scale = quantile(
        &s.scan_curvature.iter().map(|h| h.abs()).collect::<Vec<_>>(),
        0.95,
    );
    let residual_scale = quantile(s.scan_residual, 0.95);
    let contour: Vec<(f64, f64)> = s.contour.iter().map(|p| view.project(p)).collect();
    let measured_scale = gap_scale(s.gaps_top.iter().map(|g| g.1));
    let predicted_scale = gap_scale(s.contour_gap_mm.iter().copied());
    let curvature_key = ColourKey {
        quantity: "mean curvature",
        unit: "1/mm",
        range: (-curvature_scale, curvature_scale),
        colour: &|h| diverging(h, curvature_scale),
    };
    let residual_key = ColourKey {
        quantity: "distance to the CT",
        unit: "mm",
        range: (0.0, residual_scale),
        colour: &|d| sequential(d, residual_scale),
    };
    let gap_key = ColourKey {
        quantity: "measured gap, negative: too large",
        unit: "mm",
        range: (-measured_scale, measured_scale),
        colour: &|g| diverging(g, measured_scale),
    };
    let predicted_key = ColourKey {
        quantity: "predicted gap, negative: too large",
        unit: "mm",
        range: (-predicted_scale, predicted_scale),
        colour: &|g| diverging(g, predicted_scale),
    };
    let scan_by = |value: &[f64], key: &ColourKey<'_>| -> Vec<((f64, f64), RGBColor)> {
        keep.iter()
            .filter_map(|&i| Some((view.project(&s.scan[i]), (key.colour)(*value.get(i)?))))
            .collect()
    };
    let gap_points: Vec<((f64, f64), RGBColor)> = s
        .gaps_top
        .iter()
        .map(|(p, g)| (view.project(p), (gap_key.colour)(*g)))
        .collect();
    let predicted_points: Vec<((f64, f64), RGBColor)> = s
        .contour
        .iter()
        .zip(s.contour_gap_mm)
        .map(|(p, g)| (view.project(p), (predicted_key.colour)(*g)))
        .collect();
    let (planned, cut) = (!r.toolpath_base.is_empty(), !s.gaps_top.is_empty());
    let mut figures = vec![
        (
            "The defect contour over the registered scan",
            "Scan points coloured by mean curvature (blue concave, red convex, saturating at the 95th percentile); the extracted contour in red.",
            map_figure(
                "Contour over the scan (mean curvature)",
                &scan_by(s.scan_curvature, &curvature_key),
                &contour,
                "contour plane",
                &curvature_key,
            )?,
        ),
        (
            "Registration residual map",
            "Each scan point's distance to the CT surface after registration (dark: far); the open defect stands out, the bone around it should be light.",
            map_figure(
                "Registration residual (distance to the CT)",
                &scan_by(s.scan_residual, &residual_key),
                &contour,
                "contour plane",
                &residual_key,
            )?,
        ),
    ];
    if planned {
        figures.push((
            "Predicted gap along the contour",
            "Each contour station coloured by the gap the plan predicts at the implant's top face (red: gap, blue: implant too large).",
            map_figure(
                "Predicted gap at the top face",
                &predicted_points,
                &[],
                "contour plane",
                &predicted_key,
            )?,
        ));
        figures.push((
            "Toolpath",
            "The cutter tip's path in the robot base with every 25th tool axis (8 mm of it), seen from above.",
            toolpath_figure(r.toolpath_base)?,
        ));
    }
    if cut {
        figures.push((
            "Measured gap along the edge, top face",
            "Each true edge point coloured by the gap the simulated cut left (red: gap, blue: implant too large).",
            map_figure(
                "Gap at the top face",
                &gap_points,
                &[],
                "contour plane",
                &gap_key,
            )?,
        ));
        figures.push((
            "Gap profile",
            "The gap along the edge's length at the top and bottom faces.",
            gap_profile_figure(s.gaps_top, r.gaps_bottom)?,
        ));
        figures.push((
            "Gap histogram",
            "How many edge points have each gap.",
            histogram_figure(s.gaps_top, r.gaps_bottom)?,
        ));
    }
    let mut page = format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{0}</title>\n\
         <style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}}\
         figure{{display:inline-block;vertical-align:top;margin:0.5em}}figcaption{{max-width:560px;font-size:0.9em}}\
         table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:0.2em 0.6em;text-align:left}}\
         .refused{{border:2px solid #b00;background:#fee;padding:0.6em 1em}}</style>\n\
         </head><body><h1>{0}</h1>\n",
        escape(r.title)
    );
    if let Some(reason) = r.refused {
        page += &format!(
            "<p class=\"refused\"><strong>Refused:</strong> {}</p>\n\
             <p>No plan was written. What was found before the refusal is shown below: the scan \
             (registered to the CT when the registration succeeded) and the contour once it was \
             extracted (a contour point a message names is its station index here and in \
             <code>contour.ply</code>).</p>\n",
            escape(reason)
        );
    }
    page += "<h2>Figures</h2>\n<table><tr><th>figure</th><th>value</th></tr>\n";
    for (name, value) in r.table {
        page += &format!(
            "<tr><td>{}</td><td>{}</td></tr>\n",
            escape(name),
            escape(value)
        );
    }
    page += "</table>\n";
    page += &section(s);
    for (title, caption, figure) in figures {
        page += &format!(
            "<figure><h2>{}</h2>{figure}<figcaption>{}</figcaption></figure>\n",
            escape(title),
            escape(caption)
        );
    }
    page += "</body></html>\n";
    Ok(page)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ring(n: u32, radius: f64) -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| {
                let t = std::f64::consts::TAU * f64::from(i) / f64::from(n);
                Point3::new(radius * t.cos(), radius * t.sin(), 5.0)
            })
            .collect()
    }

    /// The page of `scene`, with the toolpath's points in the base as in the CT.
    fn page(scene: Scene<'_>, refused: Option<&str>) -> String {
        let table = [("mean gap".to_string(), "0.1 mm".to_string())];
        let toolpath = scene.toolpath;
        let gaps = scene.gaps_top;
        html(&ReportInputs {
            title: "test <report>",
            refused,
            scene,
            toolpath_base: toolpath,
            gaps_bottom: gaps,
            table: &table,
        })
        .unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn the_report_is_one_page_with_every_figure_inline() {
        let points = ring(100, 10.0);
        let values: Vec<f64> = (0..100).map(|i| f64::from(i) * 1e-3).collect();
        let tool: Vec<(Point3<f64>, Vector3<f64>)> =
            points.iter().map(|p| (*p, Vector3::z())).collect();
        let gaps: Vec<(Point3<f64>, f64)> = points.iter().map(|p| (*p, 0.1)).collect();
        let relief = vec![false; 100];
        let faces = [[0u32, 1, 2]];
        let scene = Scene {
            scan: &points,
            scan_curvature: &values,
            scan_residual: &values,
            ct: &points,
            contour: &points,
            contour_gap_mm: &values,
            contour_relief: &relief,
            toolpath: &tool,
            implant: (&points, &faces),
            gaps_top: &gaps,
        };
        let cut = page(scene, None);
        // Contour, residual, predicted gap, toolpath; the measured gap map, profile, histogram.
        assert_eq!(cut.matches("<svg").count(), 7);
        // Every colour-mapped figure has its colour bar with the quantity and unit.
        for key in [
            "mean curvature (1/mm)",
            "distance to the CT (mm)",
            "predicted gap, negative: too large (mm)",
            "measured gap, negative: too large (mm)",
        ] {
            assert!(cut.contains(key), "no colour bar {key:?}");
        }
        assert!(cut.contains("test &lt;report&gt;") && !cut.contains("Refused"));
        assert!(cut.contains("id=\"kerf-scene\""), "the 3D view");
        assert!(!cut.contains(" src="), "self-contained");
        // Before the cut: no measured-gap figures.
        let planned = page(
            Scene {
                gaps_top: &[],
                ..scene
            },
            None,
        );
        assert_eq!(planned.matches("<svg").count(), 4);
        assert!(!planned.contains("measured gap"));
    }

    #[test]
    fn a_refused_plan_says_why_first_and_shows_the_scan_and_contour() {
        let scan = ring(300, 30.0);
        let contour = ring(80, 20.0);
        let values = vec![0.01; 300];
        let scene = Scene {
            scan: &scan,
            scan_curvature: &values,
            scan_residual: &values,
            ct: &scan,
            contour: &contour,
            contour_gap_mm: &[],
            contour_relief: &[],
            toolpath: &[],
            implant: (&[], &[]),
            gaps_top: &[],
        };
        let text = page(
            scene,
            Some("the cutter path crosses itself near contour point 12"),
        );
        let banner =
            text.find("Refused:</strong> the cutter path crosses itself near contour point 12");
        let figures = text.find("<svg");
        assert!(
            banner.is_some() && banner < figures,
            "the reason comes first"
        );
        // The contour over the scan and the residual map; no toolpath, no gaps.
        assert_eq!(text.matches("<svg").count(), 2);
        assert!(text.contains("id=\"kerf-scene\""), "the 3D view");
        // Without a contour the views look at the scan.
        let none = page(
            Scene {
                contour: &[],
                ..scene
            },
            Some("registration refused"),
        );
        assert_eq!(none.matches("<svg").count(), 2);
    }
}
