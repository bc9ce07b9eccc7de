//! The two-scan chain (the seed's third limitation): when the defect scan sees too little intact
//! skull to register on its own (drapes, retractors, a large defect), a first scan taken with
//! fiducial spheres fixed on the drape is registered to the CT, and the defect scan, which sees
//! the same spheres, is registered to the first through their centres:
//! `Scan -> Ct = (DrapeScan -> Ct) ∘ (Scan -> DrapeScan)`.
//!
//! Each sphere's centre is fitted to the scan points within a radius of a rough seed position
//! (a click, or the previous scan's centre); the centres are matched by order. The paired fit's
//! fiducial registration error tells whether a sphere moved between the scans, and is refused
//! above a limit.

use nalgebra::Point3;
use serde::Serialize;

use crate::frames::{Ct, DrapeScan, Rigid, Scan};
use crate::registration::landmarks::{PairedFit, PairedPointError, fit_rigid};
use crate::sphere_fit::{Sphere, SphereFitError, fit_sphere};

/// Why the chain was refused.
#[derive(Debug, Clone, PartialEq)]
pub enum TwoScanError {
    /// A sphere could not be fitted near its seed.
    Sphere {
        /// Index of the sphere.
        index: usize,
        /// Scan points found within the search radius.
        points: usize,
        /// Why the fit failed.
        cause: SphereFitError,
    },
    /// A fitted sphere's radius differs from the fiducials' nominal radius: not a fiducial.
    WrongRadius {
        /// Index of the sphere.
        index: usize,
        /// Fitted radius, mm.
        radius_mm: f64,
    },
    /// The centres give no transform (fewer than three, collinear).
    Fit(PairedPointError),
    /// The centres do not match (a sphere moved on the drape between the scans, or the order
    /// differs).
    FreTooLarge {
        /// RMS fiducial registration error, mm.
        fre_rms_mm: f64,
        /// Limit, mm.
        limit_mm: f64,
    },
}

impl std::fmt::Display for TwoScanError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TwoScanError::Sphere {
                index,
                points,
                cause,
            } => write!(
                f,
                "drape fiducial {index}: no sphere from the {points} scan points near its seed ({cause}); \
                 check the seed position and that the scan sees the sphere"
            ),
            TwoScanError::WrongRadius { index, radius_mm } => write!(
                f,
                "drape fiducial {index}: the points near the seed fit a sphere of radius {radius_mm:.2} mm, \
                 not a fiducial; move the seed onto the sphere"
            ),
            TwoScanError::Fit(e) => write!(f, "drape fiducials: {e}"),
            TwoScanError::FreTooLarge {
                fre_rms_mm,
                limit_mm,
            } => write!(
                f,
                "two-scan chain refused: the drape fiducials disagree by {fre_rms_mm:.3} mm RMS (limit {limit_mm:.3} mm); \
                 a sphere moved between the scans, or the spheres are listed in a different order"
            ),
        }
    }
}

impl std::error::Error for TwoScanError {}

/// The drape fiducials: their nominal radius and the limits of the chain.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DrapeFiducials {
    /// Nominal sphere radius, mm.
    pub radius_mm: f64,
    /// Largest accepted difference between a fitted radius and the nominal one, mm.
    pub radius_tolerance_mm: f64,
    /// Scan points within this distance of a seed are fitted (a little over the radius), mm.
    pub search_radius_mm: f64,
    /// Largest accepted RMS fiducial registration error between the scans, mm.
    pub max_fre_mm: f64,
}

impl Default for DrapeFiducials {
    fn default() -> Self {
        Self {
            radius_mm: 4.0,
            radius_tolerance_mm: 0.3,
            search_radius_mm: 6.0,
            max_fre_mm: 0.3,
        }
    }
}

/// The chained registration.
#[derive(Debug, Clone, Copy)]
pub struct TwoScanChain {
    /// The defect scan onto the first scan, with its FRE.
    pub scan_to_drape: PairedFit<Scan, DrapeScan>,
    /// The defect scan onto the CT.
    pub scan_to_ct: Rigid<Scan, Ct>,
}

/// Fits each fiducial sphere to the points of `points` near its seed (in the scan's own frame).
pub fn fit_fiducials(
    points: &[Point3<f64>],
    seeds: &[Point3<f64>],
    fiducials: &DrapeFiducials,
) -> Result<Vec<Sphere>, TwoScanError> {
    seeds
        .iter()
        .enumerate()
        .map(|(index, seed)| {
            let near: Vec<Point3<f64>> = points
                .iter()
                .filter(|p| (*p - seed).norm() <= fiducials.search_radius_mm)
                .copied()
                .collect();
            let sphere = fit_sphere(&near).map_err(|cause| TwoScanError::Sphere {
                index,
                points: near.len(),
                cause,
            })?;
            if (sphere.radius_mm - fiducials.radius_mm).abs() > fiducials.radius_tolerance_mm {
                return Err(TwoScanError::WrongRadius {
                    index,
                    radius_mm: sphere.radius_mm,
                });
            }
            Ok(sphere)
        })
        .collect()
}

/// Chains the defect scan to the CT through the first scan: `drape_centres` and `scan_centres`
/// are the same spheres in the same order.
pub fn chain(
    drape_to_ct: &Rigid<DrapeScan, Ct>,
    drape_centres: &[Point3<f64>],
    scan_centres: &[Point3<f64>],
    fiducials: &DrapeFiducials,
) -> Result<TwoScanChain, TwoScanError> {
    let fit =
        fit_rigid::<Scan, DrapeScan>(scan_centres, drape_centres).map_err(TwoScanError::Fit)?;
    if fit.fre_rms_mm > fiducials.max_fre_mm {
        return Err(TwoScanError::FreTooLarge {
            fre_rms_mm: fit.fre_rms_mm,
            limit_mm: fiducials.max_fre_mm,
        });
    }
    Ok(TwoScanChain {
        scan_to_drape: fit,
        scan_to_ct: *drape_to_ct * fit.transform,
    })
}
