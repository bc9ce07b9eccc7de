//! What `kerf plan` tells its user about a plan: the report's figures as lines of text (the
//! registration, the contour and curve, the predicted gaps, the depth, the error budget and the
//! clearance, the insertion direction and where it turned the tool, steep walls, reliefs, a
//! recut), with the warnings apart. `report.json` holds every figure; this is its summary.

use crate::budget::{ClearanceRule, FLANK_MARGIN_COUNTED_MM};
use crate::plan::{CutDepth, MAX_TOOL_TILT_DEG, Plan};
use crate::toolpath::path::LimitCause;

/// One line of a plan's summary.
#[derive(Debug, Clone, PartialEq)]
pub enum SummaryLine {
    /// A figure.
    Info(String),
    /// Something the user must look at before cutting.
    Warning(String),
}

/// The summary of `plan`, listing at most `shown` insertion limits and reliefs (the largest
/// first; the report has them all).
pub fn summary(plan: &Plan, shown: usize) -> Vec<SummaryLine> {
    let mut lines = Vec::new();
    macro_rules! info {
        ($($arg:tt)*) => { lines.push(SummaryLine::Info(format!($($arg)*))) };
    }
    macro_rules! warning {
        ($($arg:tt)*) => { lines.push(SummaryLine::Warning(format!($($arg)*))) };
    }
    let r = &plan.report;
    info!(
        "registration: rms {:.4} mm, overlap {:.1} %, uncertainty {:.4} mm (residuals correlated over {:.0} points)",
        r.registration.icp.rms_mm,
        100.0 * r.registration.icp.overlap,
        r.registration.uncertainty_mm,
        r.registration.residual_correlation
    );
    info!(
        "contour: {} points, {:.1} mm long, threshold {:.3} mm; curve order {} ({:?}), rms {:.4} mm",
        plan.contour.len(),
        r.contour.length_mm,
        r.contour.threshold_mm,
        r.curve.order,
        r.curve.parametrization,
        r.curve.rms_mm
    );
    for (face, gap) in [("top", r.gap_top), ("bottom", r.gap_bottom)] {
        match gap {
            Some(g) => info!(
                "predicted gap at the {face}: mean {:.3} mm, max {:.3} mm, std {:.3}, rms {:.3}, {:.0} % under 1 mm, {:.0} % under 2 mm",
                g.mean_mm,
                g.max_mm,
                g.std_mm,
                g.rms_mm,
                100.0 * g.under_1mm,
                100.0 * g.under_2mm
            ),
            None if face == "bottom" && r.depth.stations_not_through > 0 => info!(
                "predicted gap at the bottom: none, the cut does not go through the implant at {} of {} stations",
                r.depth.stations_not_through,
                plan.stations.len()
            ),
            None => info!("predicted gap at the {face}: no scanned edge at that depth"),
        }
    }
    let thickness = r
        .depth
        .thickness_mm
        .map_or("no bottom found".to_string(), |[lo, hi]| {
            format!("{lo:.2} to {hi:.2} mm")
        });
    match r.depth.rule {
        CutDepth::ThroughImplant => info!(
            "depth: {:.2} mm, through the implant (its thickness along the contour: {thickness}), plus {:.2} mm on the last pass",
            r.path.depth_mm, r.path.through_mm
        ),
        CutDepth::Given(_) => info!(
            "depth: {:.2} mm as given, plus {:.2} mm on the last pass (the implant's thickness along the contour: {thickness})",
            r.path.depth_mm, r.path.through_mm
        ),
    }
    if r.depth.stations_not_through > 0 {
        warning!(
            "the cut does not go through the implant at {} of {} stations: the implant will not come free there",
            r.depth.stations_not_through,
            plan.stations.len()
        );
    }
    let b = &r.budget;
    let terms: Vec<String> = b
        .terms
        .iter()
        .map(|t| format!("{} {:.3}", t.name, t.median_mm))
        .collect();
    info!(
        "error budget (one sigma across the edge, median station, mm): {}; together {:.3}, {:.3} at the worst station",
        terms.join(", "),
        b.total.median_mm,
        b.total.max_mm
    );
    match b.rule {
        ClearanceRule::Auto => info!(
            "clearance: {:.3} mm (auto: three sigmas at the 99th-percentile station)",
            b.clearance_mm
        ),
        ClearanceRule::Given(_) => info!(
            "clearance: {:.3} mm as given (the budget asks for {:.3} mm; {} stations have three sigmas beyond it)",
            b.clearance_mm, b.needed_mm, b.stations_over
        ),
    }
    if b.flank_margin.stations > 0 {
        info!(
            "leaning flanks: {} stations move inward by more than {} mm beyond the clearance, up to {:.3} mm ({:.3} mm at the median station; an error along the insertion direction crosses the edge by the flank's lean times its size)",
            b.flank_margin.stations,
            FLANK_MARGIN_COUNTED_MM,
            b.flank_margin.max_mm,
            b.flank_margin.median_mm
        );
    }
    let i = &r.insertion;
    info!(
        "insertion: along ({:.3}, {:.3}, {:.3}) in the implant frame ({:?}, {:.1} degrees from the contour's normal)",
        i.direction[0], i.direction[1], i.direction[2], i.rule, i.tilt_deg
    );
    let mut limits: Vec<_> = i.limits.iter().collect();
    limits.sort_by(|a, b| b.turned_deg.total_cmp(&a.turned_deg));
    if !limits.is_empty() {
        info!(
            "the insertion direction turned the tool axis on {} stretches, {:.1} mm of the outline in all (report.json's insertion.limits); the largest:",
            limits.len(),
            limits.iter().map(|l| l.length_mm).sum::<f64>()
        );
    }
    for limit in limits.iter().take(shown) {
        let [x, y, z] = limit.point;
        info!(
            "  stations {}-{} ({:.1} mm, most at ({x:.2}, {y:.2}, {z:.2}) mm, turned {:.1} degrees): {}",
            limit.first,
            limit.last,
            limit.length_mm,
            limit.turned_deg,
            match limit.cause {
                LimitCause::Undercut =>
                    "the wall is undercut; the implant leaves a gap below its top",
                LimitCause::WallBelow =>
                    "the wall below narrows the hole; the flank leans out to clear it",
                LimitCause::ToolLean =>
                    "the axis leans as far as the tool may (its tilt, or its cutter clear of the kept part across a notch)",
            }
        );
    }
    let mut steep: Vec<_> = i.steep_walls.iter().collect();
    steep.sort_by(|a, b| b.overlap_mm.total_cmp(&a.overlap_mm));
    if let Some(worst) = steep.first() {
        let [x, y, z] = worst.point;
        warning!(
            "on {} stretches ({:.1} mm of the outline; report.json's insertion.steep_walls) the wall \
             narrows the hole faster than the tool can lean ({} degrees from the base's +z); the outline \
             moves inward there, most at ({x:.2}, {y:.2}, {z:.2}) mm: by {:.2} mm for an overlap of \
             {:.2} mm. Where the inset is less than the overlap the implant may meet the wall: check it \
             seats, and trim or plan a recut from its scan if not",
            steep.len(),
            steep.iter().map(|s| s.length_mm).sum::<f64>(),
            MAX_TOOL_TILT_DEG,
            worst.inset_mm,
            worst.overlap_mm
        );
    }
    let mut reliefs: Vec<_> = r.reliefs.iter().collect();
    reliefs.sort_by(|a, b| b.depth_mm.total_cmp(&a.depth_mm));
    if !reliefs.is_empty() {
        info!(
            "{} reliefs (report.json's reliefs); the deepest:",
            reliefs.len()
        );
    }
    for relief in reliefs.iter().take(shown) {
        let [x, y, z] = relief.point;
        info!(
            "  stations {}-{} ({:.1} mm of the outline, deepest at ({x:.2}, {y:.2}, {z:.2}) mm in the implant frame): the cut goes {:.2} mm past the outline so that the implant goes in",
            relief.first, relief.last, relief.length_mm, relief.depth_mm
        );
    }
    if let Some(recut) = &r.recut {
        info!(
            "recut: the first cut lies {:.3} mm and {:.3} degrees off the plan (aimed through its inverse); {} stations too large by more than {:.2} mm, at most {:.2} mm; {} stretches, {:.1} of {:.1} mm of the outline",
            recut.offset_mm,
            recut.rotation_deg,
            recut.stations_too_large,
            recut.threshold_mm,
            recut.worst_mm,
            recut.stretches.len(),
            recut.recut_mm,
            recut.outline_mm
        );
    }
    lines
}
