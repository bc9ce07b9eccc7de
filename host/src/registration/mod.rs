//! Registration of the intraoperative scan to the preoperative CT model: landmarks for the initial
//! pose, the CT outer table as the only target, then robust ICP.
//!
//! - [`landmarks`]: paired-point rigid fit and the landmark file;
//! - [`initial_pose`]: the pose registration starts from (landmark pairs, checked, or a file);
//! - [`outer_table`]: which CT vertices a scan can see;
//! - [`icp`]: robust point-to-plane ICP with explicit failure;
//! - [`coverage`]: whether the CT covers the scanned region (no scan past an open edge of it);
//! - [`two_scan`]: a defect scan chained to the CT through drape fiducials seen in a first scan.

pub mod coverage;
pub mod icp;
pub mod initial_pose;
pub mod landmarks;
pub mod outer_table;
pub mod two_scan;

use std::collections::BTreeMap;
use std::time::Instant;

use nalgebra::Point3;
use serde::Serialize;

use crate::frames::{Ct, Rigid, Scan};
use crate::mesh::TriMesh;
use icp::{IcpError, IcpParams, IcpResult, IcpTarget};
use outer_table::{BadMesh, VisibilityParams};

/// How to pick the CT vertices the scan may match.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
pub enum OuterTableRule {
    /// Vertices visible from outside along their normal cone (default).
    #[default]
    Visibility,
    /// The seed's rule `(q - o) . n > 0` (reference).
    Seed,
    /// Every CT vertex (only for CT models that are a single surface already).
    All,
}

/// Seconds spent per stage.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct StageTimes {
    /// CT vertex normals.
    pub ct_normals_s: f64,
    /// Outer-table selection.
    pub outer_table_s: f64,
    /// Scan rim removal and normals.
    pub scan_normals_s: f64,
    /// Target k-d tree.
    pub target_index_s: f64,
    /// The ICP itself.
    pub icp_s: f64,
}

impl StageTimes {
    /// All stages.
    pub fn total_s(&self) -> f64 {
        self.ct_normals_s
            + self.outer_table_s
            + self.scan_normals_s
            + self.target_index_s
            + self.icp_s
    }
}

/// A successful registration with everything a report needs.
#[derive(Debug, Clone, Serialize)]
pub struct Registration {
    /// The ICP outcome (transform, residual, overlap, iterations).
    pub icp: IcpResult,
    /// CT vertices kept as the outer table.
    pub outer_table_vertices: usize,
    /// CT vertices in all (0 when registered to a prepared target).
    pub ct_vertices: usize,
    /// Scan points used.
    pub scan_points: usize,
    /// How many scan points' residuals move together (1 when independent): the CT mesh's
    /// faceting and the scan's own smoothing make neighbouring residuals alike, so the pose is
    /// pinned down by fewer independent measurements than there are points (see
    /// [`residual_correlation`]).
    pub residual_correlation: f64,
    /// The pose's one-sigma uncertainty at the patch radius with that correlation counted: the
    /// ICP's own figure (independent residuals) times the root of `residual_correlation`, mm.
    pub uncertainty_mm: f64,
    /// Per-stage timings.
    pub times: StageTimes,
}

/// Why a registration failed.
#[derive(Debug)]
pub enum RegistrationError {
    /// The CT mesh could not be ray-cast.
    Mesh(BadMesh),
    /// The outer-table rule kept no vertex.
    EmptyOuterTable,
    /// The ICP refused to return a pose.
    Icp(IcpError),
}

impl std::fmt::Display for RegistrationError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RegistrationError::Mesh(e) => e.fmt(f),
            RegistrationError::EmptyOuterTable => f.write_str(
                "no CT vertex was classified as outer table: is the CT mesh wound inside out?",
            ),
            RegistrationError::Icp(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for RegistrationError {}

/// Selects the outer table of `ct` by `rule`: one flag per CT vertex.
pub fn select_outer_table(
    ct: &TriMesh,
    rule: OuterTableRule,
    times: &mut StageTimes,
) -> Result<Vec<bool>, BadMesh> {
    let t = Instant::now();
    let normals = ct.vertex_normals();
    times.ct_normals_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let mask = match rule {
        OuterTableRule::Visibility => {
            outer_table::visible_from_outside(ct, &normals, &VisibilityParams::default())?
        }
        OuterTableRule::Seed => outer_table::seed_rule(ct, &normals),
        OuterTableRule::All => vec![true; ct.vertices.len()],
    };
    times.outer_table_s = t.elapsed().as_secs_f64();
    Ok(mask)
}

/// The CT's outer table by `rule`, indexed as the ICP target (also the surface the contour is
/// measured against).
pub fn outer_table_target(
    ct: &TriMesh,
    rule: OuterTableRule,
    times: &mut StageTimes,
) -> Result<IcpTarget, RegistrationError> {
    let mask = select_outer_table(ct, rule, times).map_err(RegistrationError::Mesh)?;
    let t = Instant::now();
    let target =
        IcpTarget::new(ct.select_vertices(&mask).0).ok_or(RegistrationError::EmptyOuterTable)?;
    times.target_index_s = t.elapsed().as_secs_f64();
    Ok(target)
}

/// Registers `scan` to `ct`: outer table by `rule`, then ICP from `initial`.
pub fn register(
    ct: &TriMesh,
    scan: &TriMesh,
    initial: Rigid<Scan, Ct>,
    rule: OuterTableRule,
    params: &IcpParams,
) -> Result<Registration, RegistrationError> {
    let mut times = StageTimes::default();
    let target = outer_table_target(ct, rule, &mut times)?;
    let mut registration = register_to_target(
        &target,
        scan,
        &scan.boundary_vertices(),
        initial,
        params,
        times,
    )?;
    registration.ct_vertices = ct.vertices.len();
    Ok(registration)
}

/// Registers `scan` to a prepared outer-table target; `scan_rim` flags the scan's vertices on
/// its boundary ([`TriMesh::boundary_vertices`]), `times` carries the stages already run.
pub fn register_to_target(
    target: &IcpTarget,
    scan: &TriMesh,
    scan_rim: &[bool],
    initial: Rigid<Scan, Ct>,
    params: &IcpParams,
    mut times: StageTimes,
) -> Result<Registration, RegistrationError> {
    let t = Instant::now();
    // The scan's own rim is left out: partial coverage and unreliable normals there would pull the
    // pose toward whatever lies beyond it (on the phantoms: the defect wall).
    let keep: Vec<bool> = scan_rim.iter().map(|b| !b).collect();
    let (scan, _) = scan.select_vertices(&keep);
    let scan_normals = scan.normals_or_computed();
    times.scan_normals_s = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let icp = icp::register(&scan.vertices, &scan_normals, target, initial, params)
        .map_err(RegistrationError::Icp)?;
    times.icp_s = t.elapsed().as_secs_f64();
    let in_ct: Vec<Point3<f64>> = scan
        .vertices
        .iter()
        .step_by(CORRELATION_STRIDE)
        .map(|p| icp.transform.apply(p))
        .collect();
    let gate_mm = 6.0 * icp.residual_scale_mm;
    let residual_correlation = residual_correlation(target, &in_ct, gate_mm, CORRELATION_STRIDE);
    Ok(Registration {
        uncertainty_mm: icp.uncertainty_mm * residual_correlation.sqrt(),
        residual_correlation,
        icp,
        outer_table_vertices: target.len(),
        ct_vertices: 0,
        scan_points: scan.vertices.len(),
        times,
    })
}

/// Side of the cubes over which residuals are summed to measure their correlation, mm: a few CT
/// voxels, the scale of the mesh's faceting.
const CORRELATION_CELL_MM: f64 = 5.0;

/// Every how many scan points the correlation is measured on.
const CORRELATION_STRIDE: usize = 4;

/// How many of the scan's points move together in their residuals to the `target`: the
/// residuals `r` of `points` (registered, every `stride`-th scan point, those within `gate_mm`)
/// summed per cube of `CORRELATION_CELL_MM` (5 mm), `m = sum_c (sum r)^2 / sum r^2`, which is 1 for
/// independent residuals and the points per cube when a cube's residuals are all alike; scaled
/// from the subsample to every point as `1 + stride (m - 1)`. At least 1.
pub fn residual_correlation(
    target: &IcpTarget,
    points: &[Point3<f64>],
    gate_mm: f64,
    stride: usize,
) -> f64 {
    let mut cells: BTreeMap<[i64; 3], f64> = BTreeMap::new();
    let mut squares = 0.0;
    for (p, d) in points.iter().zip(target.signed_distances(points)) {
        let Some((r, _)) = d else {
            continue;
        };
        if r.abs() > gate_mm {
            continue;
        }
        let key = [p.x, p.y, p.z].map(|c| (c / CORRELATION_CELL_MM).floor() as i64);
        *cells.entry(key).or_default() += r;
        squares += r * r;
    }
    if squares <= 0.0 {
        return 1.0;
    }
    let m = cells.values().map(|s| s * s).sum::<f64>() / squares;
    (1.0 + stride as f64 * (m - 1.0)).max(1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regression: the cells' sums were added in a hash map's order, random per map, so the same
    /// points gave a correlation (and the registration's uncertainty, and the clearance) that
    /// differed in the last bits between runs.
    #[test]
    fn regression_residual_correlation_summed_in_hash_order() {
        // A 200 mm square plate of 2 mm triangles, and points above and below it in 1600 cells.
        let Some(target) = IcpTarget::new(crate::mesh::plate(100, 2.0)) else {
            panic!("a plate is a target");
        };
        let points: Vec<Point3<f64>> = (0..20_000)
            .map(|k| {
                let t = f64::from(k);
                Point3::new(
                    1.0 + (t * 0.618_034).fract() * 198.0,
                    1.0 + (t * 0.414_214).fract() * 198.0,
                    0.3 * (t * 1.732_05).sin() + 0.1 * ((t * 0.01).floor()).cos(),
                )
            })
            .collect();
        let first = residual_correlation(&target, &points, 1.0, 4);
        assert!(first > 1.0, "correlated residuals: {first}");
        for _ in 0..20 {
            let again = residual_correlation(&target, &points, 1.0, 4);
            assert_eq!(again.to_bits(), first.to_bits(), "{again} != {first}");
        }
    }
}
