//! The error budget: the error the plan expects across the edge at each contour station, from
//! what the planner knows, and the clearance that keeps the implant from being too large.
//!
//! Each term is a one-sigma error across the edge (in the surface, normal to the outline), mm:
//! - **contour**: the extracted edge's own scatter about the fitted curve near the station (the
//!   RMS distance of the nearest contour points to the curve);
//! - **registration**: the scan-to-CT pose's uncertainty with the residuals' correlation counted
//!   ([`crate::registration::Registration::uncertainty_mm`]);
//! - **localization**: the implant's fiducial fit, Fitzpatrick's target error at the station
//!   ([`crate::calibration::fiducials::target_error_mm`]) from the touch error the fit's FRE
//!   implies or the cell's stated touch error, whichever is larger, one of three directions;
//! - **TCP** and **robot**: the cell's stated tool-centre-point calibration residual and the
//!   robot's repeatability, both given at three sigma.
//!
//! They are independent, so they add in quadrature. The clearance at a station is three of its
//! sigmas; `auto` takes the clearance that 99 % of the stations need, for the whole outline, so
//! that the gap is even, and refuses a budget that needs more than the largest clearance allowed;
//! a given clearance is taken as it is, with the stations it leaves uncovered counted.
//!
//! All but the contour term are errors of a point in space, as large along the insertion
//! direction as across the edge. A flank leaning out by `lean` (the tangent of its angle from
//! the insertion direction) moves across the edge by `lean` times an error along that
//! direction, so a steep flank's station needs more than the clearance covers:
//! [`ErrorBudget::flank_margin`] gives each station the inset that makes up the difference.

use nalgebra::Point3;
use serde::Serialize;

use crate::calibration::fiducials::{target_error_mm, touch_error_from_fre};
use crate::gap::distance_to_closed_polyline;
use crate::spatial::PointIndex;
use crate::stats::median;

/// The cell's own error figures (its data sheet and calibration record).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CellErrors {
    /// One touch of a fiducial with the calibrated tool, one sigma per axis, mm.
    pub touch_sigma_mm: f64,
    /// The TCP calibration's residual, three sigma, mm.
    pub tcp_3sigma_mm: f64,
    /// The robot's repeatability, three sigma, mm (ISO 9283, the data sheet).
    pub robot_3sigma_mm: f64,
}

impl Default for CellErrors {
    /// The LBR iiwa 7 R800 (±0.1 mm repeatability), a pivot calibration to 0.1 mm and touches
    /// to 0.1 mm per axis.
    fn default() -> Self {
        Self {
            touch_sigma_mm: 0.1,
            tcp_3sigma_mm: 0.1,
            robot_3sigma_mm: 0.1,
        }
    }
}

/// How the clearance is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum ClearanceRule {
    /// From the budget: three sigmas at the 99th-percentile station.
    Auto,
    /// This many mm, whatever the budget.
    Given(f64),
}

/// The implant's localization as the budget needs it.
#[derive(Debug, Clone, PartialEq)]
pub struct Localization {
    /// The fiducials' centres, implant frame, mm.
    pub fiducials: Vec<Point3<f64>>,
    /// The fit's RMS fiducial registration error, mm.
    pub fre_rms_mm: f64,
}

/// What the budget is made from.
pub struct BudgetInputs<'a> {
    /// The contour points, CT (= implant) frame.
    pub contour: &'a [Point3<f64>],
    /// The fitted curve, densely sampled.
    pub curve: &'a [Point3<f64>],
    /// The stations on the implant's top, implant frame.
    pub stations: &'a [Point3<f64>],
    /// The registration's one-sigma uncertainty, mm.
    pub registration_sigma_mm: f64,
    /// The implant's localization; none for a plan left in the implant frame.
    pub localization: Option<&'a Localization>,
    /// The cell's figures.
    pub cell: CellErrors,
}

/// One term of the budget over the stations, one sigma across the edge, mm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BudgetTerm {
    /// What it is.
    pub name: &'static str,
    /// Its median over the stations, mm.
    pub median_mm: f64,
    /// Its largest, mm.
    pub max_mm: f64,
}

/// The budget, and the clearance it led to.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorBudget {
    /// The terms.
    pub terms: Vec<BudgetTerm>,
    /// All terms together (root sum of squares), median and largest over the stations, mm.
    pub total: BudgetTerm,
    /// Three sigmas at the 99th-percentile station, mm.
    pub needed_mm: f64,
    /// How the clearance was chosen.
    pub rule: ClearanceRule,
    /// The clearance the cut leaves inside the contour, mm.
    pub clearance_mm: f64,
    /// Stations whose three sigmas exceed the clearance.
    pub stations_over: usize,
    /// The touch error used, 3D RMS, mm (the larger of the FRE's and the cell's).
    pub touch_error_mm: Option<f64>,
    /// Where steep flanks needed more than the clearance (see [`ErrorBudget::flank_margin`]).
    pub flank_margin: FlankMargin,
    /// Per station, all terms together, one sigma, mm.
    #[serde(skip)]
    pub station_sigma_mm: Vec<f64>,
    /// Per station, the contour term, one sigma, mm.
    #[serde(skip)]
    pub station_contour_sigma_mm: Vec<f64>,
    /// Per station, the terms that are errors in space (all but the contour's), one sigma along
    /// any direction, mm.
    #[serde(skip)]
    pub station_spatial_sigma_mm: Vec<f64>,
}

/// The stations whose flank leans so far that errors along the insertion direction, moving the
/// flank across the edge, need more than the clearance.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct FlankMargin {
    /// How many stations need more than [`FLANK_MARGIN_COUNTED_MM`].
    pub stations: usize,
    /// The median over all stations of what each needed beyond the clearance, mm.
    pub median_mm: f64,
    /// The most one needed beyond the clearance, mm.
    pub max_mm: f64,
}

/// Contour points whose scatter about the curve gives a station's contour term.
const SCATTER_NEIGHBOURS: usize = 12;

/// Least flank margin a station is counted for in [`FlankMargin::stations`], mm.
pub const FLANK_MARGIN_COUNTED_MM: f64 = 0.01;

/// Share of the stations the automatic clearance covers at three sigma.
const COVERED_SHARE: f64 = 0.99;

/// Why the budget cannot promise a fit.
#[derive(Debug, Clone, PartialEq)]
pub struct BudgetTooLarge {
    /// The clearance needed, mm.
    pub needed_mm: f64,
    /// The largest allowed, mm.
    pub limit_mm: f64,
    /// The largest term at the median station.
    pub largest: BudgetTerm,
}

impl std::fmt::Display for BudgetTooLarge {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the error budget needs a clearance of {:.2} mm, more than the {:.2} mm allowed: the \
             implant would sit loose. Its largest term is the {} (sigma {:.3} mm, its median over \
             the stations): {}",
            self.needed_mm,
            self.limit_mm,
            self.largest.name,
            self.largest.median_mm,
            match self.largest.name {
                "contour" => "rescan the defect's edge",
                "registration" => "scan a larger area of intact bone around the defect",
                "localization" => "touch the fiducials again, or more of them",
                _ => "recalibrate the tool and check the robot",
            }
        )
    }
}

impl std::error::Error for BudgetTooLarge {}

/// The budget at every station and the clearance by `rule`; refused when the budget needs more
/// than `max_clearance_mm`.
pub fn error_budget(
    inputs: &BudgetInputs<'_>,
    rule: ClearanceRule,
    max_clearance_mm: f64,
) -> Result<ErrorBudget, BudgetTooLarge> {
    let residuals: Vec<f64> = inputs
        .contour
        .iter()
        .map(|p| distance_to_closed_polyline(p, inputs.curve))
        .collect();
    let contour_sigma: Vec<f64> = match PointIndex::new(inputs.contour) {
        Ok(index) => inputs
            .stations
            .iter()
            .map(|s| {
                let near = index.nearest_k(s, SCATTER_NEIGHBOURS);
                let sum: f64 = near.iter().map(|&i| residuals[i as usize].powi(2)).sum();
                (sum / near.len().max(1) as f64).sqrt()
            })
            .collect(),
        Err(_) => vec![0.0; inputs.stations.len()],
    };
    let touch_error_mm = inputs.localization.map(|l| {
        let from_fre = touch_error_from_fre(l.fre_rms_mm, l.fiducials.len()).unwrap_or(0.0);
        from_fre.max(inputs.cell.touch_sigma_mm * 3f64.sqrt())
    });
    let localization: Vec<f64> = inputs
        .stations
        .iter()
        .map(|s| match (inputs.localization, touch_error_mm) {
            (Some(l), Some(fle)) => target_error_mm(&l.fiducials, fle, s) / 3f64.sqrt(),
            _ => 0.0,
        })
        .collect();
    let n = inputs.stations.len();
    let constant = |v: f64| vec![v; n];
    let columns: [(&'static str, Vec<f64>); 5] = [
        ("contour", contour_sigma),
        ("registration", constant(inputs.registration_sigma_mm)),
        ("localization", localization),
        ("TCP calibration", constant(inputs.cell.tcp_3sigma_mm / 3.0)),
        (
            "robot repeatability",
            constant(inputs.cell.robot_3sigma_mm / 3.0),
        ),
    ];
    let summary = |name: &'static str, values: &[f64]| BudgetTerm {
        name,
        median_mm: median(&mut values.to_vec()).unwrap_or(0.0),
        max_mm: values.iter().copied().fold(0.0, f64::max),
    };
    let quadrature = |columns: &[(&'static str, Vec<f64>)]| -> Vec<f64> {
        (0..n)
            .map(|i| {
                columns
                    .iter()
                    .map(|(_, v)| v[i].powi(2))
                    .sum::<f64>()
                    .sqrt()
            })
            .collect()
    };
    let station_sigma_mm = quadrature(&columns);
    // The contour term comes first: the rest are errors in space.
    let station_spatial_sigma_mm = quadrature(&columns[1..]);
    let mut sorted = station_sigma_mm.clone();
    sorted.sort_by(f64::total_cmp);
    let at = ((COVERED_SHARE * n as f64).ceil() as usize).clamp(1, n.max(1)) - 1;
    let needed_mm = 3.0 * sorted.get(at).copied().unwrap_or(0.0);
    let terms: Vec<BudgetTerm> = columns.iter().map(|(k, v)| summary(k, v)).collect();
    let [(_, station_contour_sigma_mm), ..] = columns;
    let clearance_mm =
        match rule {
            ClearanceRule::Auto if needed_mm > max_clearance_mm => {
                // Five terms: there is always a largest.
                let largest = terms.iter().copied().fold(terms[0], |m, t| {
                    if t.median_mm > m.median_mm { t } else { m }
                });
                return Err(BudgetTooLarge {
                    needed_mm,
                    limit_mm: max_clearance_mm,
                    largest,
                });
            }
            ClearanceRule::Auto => needed_mm,
            ClearanceRule::Given(mm) => mm,
        };
    Ok(ErrorBudget {
        total: summary("total", &station_sigma_mm),
        stations_over: station_sigma_mm
            .iter()
            .filter(|s| 3.0 * **s > clearance_mm)
            .count(),
        terms,
        needed_mm,
        rule,
        clearance_mm,
        touch_error_mm,
        flank_margin: FlankMargin::default(),
        station_sigma_mm,
        station_contour_sigma_mm,
        station_spatial_sigma_mm,
    })
}

impl ErrorBudget {
    /// How much more than the clearance each station needs for its flank's lean (`leans`, the
    /// tangent of each flank's angle from the insertion direction), mm, and the summary of it
    /// kept in [`ErrorBudget::flank_margin`]. A station's error across the edge at its flank is
    /// its across-the-edge sigma and `lean` times its sigma in space (along the insertion
    /// direction) in quadrature; it needs three of that, and the clearance covers what it can.
    /// A given clearance is taken as it is: no station needs more.
    pub fn flank_margin(&mut self, leans: &[f64]) -> Vec<f64> {
        let margin: Vec<f64> = self
            .station_sigma_mm
            .iter()
            .zip(&self.station_spatial_sigma_mm)
            .zip(leans)
            .map(|((across, spatial), lean)| match self.rule {
                ClearanceRule::Auto => {
                    let sigma = across.hypot(lean.max(0.0) * spatial);
                    (3.0 * sigma - self.clearance_mm).max(0.0)
                }
                ClearanceRule::Given(_) => 0.0,
            })
            .collect();
        self.flank_margin = FlankMargin {
            stations: margin
                .iter()
                .filter(|m| **m > FLANK_MARGIN_COUNTED_MM)
                .count(),
            median_mm: median(&mut margin.clone()).unwrap_or(0.0),
            max_mm: margin.iter().copied().fold(0.0, f64::max),
        };
        margin
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    fn circle(radius: f64, count: usize, wobble: impl Fn(f64) -> f64) -> Vec<Point3<f64>> {
        (0..count)
            .map(|i| {
                let t = TAU * i as f64 / count as f64;
                let r = radius + wobble(t);
                Point3::new(r * t.cos(), r * t.sin(), 0.0)
            })
            .collect()
    }

    fn fiducials() -> Localization {
        Localization {
            fiducials: (0..4)
                .map(|k| {
                    let t = TAU * k as f64 / 4.0 + 0.4;
                    Point3::new(45.0 * t.cos(), 45.0 * t.sin(), -5.0)
                })
                .collect(),
            fre_rms_mm: 0.05,
        }
    }

    /// The terms combine in quadrature: a clean contour, no registration error and the cell's
    /// figures alone give three sigmas of sqrt(loc^2 + 0.033^2 + 0.033^2); a contour that
    /// scatters by 0.1 mm over a stretch raises the stations there, and so the clearance at
    /// the 99th percentile when the stretch is longer than 1 % of the outline.
    /// A circle's dense curve, its stations and a clean contour on it.
    type Outline = (Vec<Point3<f64>>, Vec<Point3<f64>>, Vec<Point3<f64>>);

    fn outline() -> Outline {
        (
            circle(25.0, 4000, |_| 0.0),
            circle(25.0, 785, |_| 0.0),
            circle(25.0, 500, |_| 0.0),
        )
    }

    #[test]
    fn the_clearance_covers_three_sigmas_of_the_terms_in_quadrature() {
        let (curve, stations, clean) = outline();
        let cell = CellErrors::default();
        let l = fiducials();
        let inputs = BudgetInputs {
            contour: &clean,
            curve: &curve,
            stations: &stations,
            registration_sigma_mm: 0.0,
            localization: Some(&l),
            cell,
        };
        let budget = error_budget(&inputs, ClearanceRule::Auto, 0.5).unwrap();
        let fle = 0.1 * 3f64.sqrt();
        let loc_max = stations
            .iter()
            .map(|s| target_error_mm(&l.fiducials, fle, s) / 3f64.sqrt())
            .fold(0.0, f64::max);
        let expected = 3.0 * (loc_max.powi(2) + 2.0 * (0.1f64 / 3.0).powi(2)).sqrt();
        assert!(
            budget.needed_mm <= expected + 1e-9 && budget.needed_mm > 0.9 * expected,
            "{} vs {expected}",
            budget.needed_mm
        );
        assert!(budget.terms[0].max_mm < 1e-3);
        assert_eq!(budget.touch_error_mm, Some(fle));

        // Alternate points 0.1 mm in and out over a fifth of the outline.
        let noisy: Vec<Point3<f64>> = clean
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let t = TAU * i as f64 / 500.0;
                let s = if t < TAU / 5.0 {
                    0.1 * if i % 2 == 0 { 1.0 } else { -1.0 }
                } else {
                    0.0
                };
                p + p.coords.normalize() * s
            })
            .collect();
        let budget = error_budget(
            &BudgetInputs {
                contour: &noisy,
                ..inputs
            },
            ClearanceRule::Auto,
            0.5,
        )
        .unwrap();
        let contour = budget.terms[0];
        assert!((contour.max_mm - 0.1).abs() < 0.01, "{contour:?}");
        assert!(budget.needed_mm > 3.0 * 0.1, "{}", budget.needed_mm);
        assert!(budget.stations_over <= stations.len() / 100);
    }

    /// On a clean contour every term is an error in space; a flank leaning 1.6 crosses the edge
    /// by 1.6 times it as well, so its station needs 3 sqrt(1 + 1.6^2) sigmas, and a vertical
    /// flank (lean 0) needs no more than the clearance.
    #[test]
    fn a_steep_flank_needs_its_lean_times_the_errors_along_the_insertion_direction() {
        let (curve, stations, clean) = outline();
        let mut budget = error_budget(
            &BudgetInputs {
                contour: &clean,
                curve: &curve,
                stations: &stations,
                registration_sigma_mm: 0.05,
                localization: None,
                cell: CellErrors::default(),
            },
            ClearanceRule::Auto,
            0.5,
        )
        .unwrap();
        let sigma = (0.05f64.powi(2) + 2.0 * (0.1f64 / 3.0).powi(2)).sqrt();
        assert!((budget.clearance_mm - 3.0 * sigma).abs() < 1e-3);
        let mut leans = vec![0.3; stations.len()];
        leans[7] = 1.6;
        leans[8] = 0.0;
        let margin = budget.flank_margin(&leans);
        let expected = 3.0 * sigma * (1.0 + 1.6f64.powi(2)).sqrt() - budget.clearance_mm;
        assert!(
            (margin[7] - expected).abs() < 1e-3,
            "{} vs {expected}",
            margin[7]
        );
        assert_eq!(margin[8], 0.0);
        let lean_03 = 3.0 * sigma * (1.0 + 0.09f64).sqrt() - budget.clearance_mm;
        assert!((margin[0] - lean_03).abs() < 1e-3, "{}", margin[0]);
        // A lean of 0.3 needs 0.009 mm more: too little to count.
        assert!(lean_03 > 0.0 && lean_03 < FLANK_MARGIN_COUNTED_MM);
        assert_eq!(budget.flank_margin.stations, 1);
        assert_eq!(budget.flank_margin.max_mm, margin[7]);
        // A given clearance is taken as it is.
        budget.rule = ClearanceRule::Given(budget.clearance_mm);
        assert!(budget.flank_margin(&leans).iter().all(|m| *m == 0.0));
        assert_eq!(budget.flank_margin.stations, 0);
    }

    #[test]
    fn a_budget_larger_than_the_allowed_clearance_is_refused_naming_its_largest_term() {
        let (curve, stations, contour) = outline();
        let inputs = BudgetInputs {
            contour: &contour,
            curve: &curve,
            stations: &stations,
            registration_sigma_mm: 0.3,
            localization: None,
            cell: CellErrors::default(),
        };
        let refused = error_budget(&inputs, ClearanceRule::Auto, 0.5).unwrap_err();
        assert_eq!(refused.largest.name, "registration");
        assert!(refused.to_string().contains("scan a larger area"));
        // A given clearance is taken as it is, with the stations it leaves uncovered counted.
        let given = error_budget(&inputs, ClearanceRule::Given(0.2), 0.5).unwrap();
        assert_eq!(given.clearance_mm, 0.2);
        assert_eq!(given.stations_over, stations.len());
    }
}
