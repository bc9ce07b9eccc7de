//! A sphere's centre and radius from points on its surface (fiducial spheres seen in a scan): an
//! algebraic least-squares fit, refined by Gauss-Newton on the geometric distances `|p - c| - r`.

use nalgebra::{Matrix4, Point3, Vector3, Vector4};
use serde::Serialize;

/// A fitted sphere.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sphere {
    /// Centre, mm.
    pub centre: [f64; 3],
    /// Radius, mm.
    pub radius_mm: f64,
    /// RMS of the points' distances to the sphere, mm.
    pub rms_mm: f64,
}

/// Why no sphere was fitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum SphereFitError {
    /// Fewer than four points.
    TooFewPoints,
    /// The points are (nearly) coplanar or otherwise do not determine a sphere.
    Degenerate,
}

impl std::fmt::Display for SphereFitError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            SphereFitError::TooFewPoints => "a sphere fit needs at least four points",
            SphereFitError::Degenerate => {
                "the points do not determine a sphere (coplanar or too few distinct)"
            }
        })
    }
}

impl std::error::Error for SphereFitError {}

/// Centre of the algebraic least-squares sphere (`|p|² = 2 c . p + d`), if determined.
pub fn algebraic_centre(points: &[Point3<f64>]) -> Option<Point3<f64>> {
    let mean = points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / points.len().max(1) as f64;
    let mut a = Matrix4::<f64>::zeros();
    let mut b = Vector4::<f64>::zeros();
    for p in points {
        let q = p.coords - mean;
        let row = Vector4::new(2.0 * q.x, 2.0 * q.y, 2.0 * q.z, 1.0);
        a += row * row.transpose();
        b += row * q.norm_squared();
    }
    let x = a.lu().solve(&b)?;
    let centre = mean + Vector3::new(x[0], x[1], x[2]);
    centre
        .iter()
        .all(|c| c.is_finite())
        .then_some(Point3::from(centre))
}

/// Fits a sphere to `points`.
pub fn fit_sphere(points: &[Point3<f64>]) -> Result<Sphere, SphereFitError> {
    if points.len() < 4 {
        return Err(SphereFitError::TooFewPoints);
    }
    let mut c = algebraic_centre(points).ok_or(SphereFitError::Degenerate)?;
    let spread = points
        .iter()
        .map(|p| (p - points[0]).norm())
        .fold(0.0, f64::max);
    let mut r = points.iter().map(|p| (p - c).norm()).sum::<f64>() / points.len() as f64;
    if !r.is_finite() || r > 1e3 * spread.max(1e-9) {
        return Err(SphereFitError::Degenerate);
    }
    for _ in 0..20 {
        // Residual r_i = |p_i - c| - r; Jacobian rows [-(p_i - c)/|p_i - c|, -1].
        let mut jtj = Matrix4::<f64>::zeros();
        let mut jtr = Vector4::<f64>::zeros();
        for p in points {
            let d = p - c;
            let len = d.norm().max(1e-12);
            let u = d / len;
            let j = Vector4::new(-u.x, -u.y, -u.z, -1.0);
            jtj += j * j.transpose();
            jtr += j * (len - r);
        }
        let step = jtj.lu().solve(&(-jtr)).ok_or(SphereFitError::Degenerate)?;
        c += Vector3::new(step[0], step[1], step[2]);
        r += step[3];
        if step.norm() < 1e-10 {
            break;
        }
    }
    let rms = (points
        .iter()
        .map(|p| ((p - c).norm() - r).powi(2))
        .sum::<f64>()
        / points.len() as f64)
        .sqrt();
    Ok(Sphere {
        centre: c.coords.into(),
        radius_mm: r,
        rms_mm: rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fits_a_noisy_cap_of_a_fiducial_sphere() {
        // A 5 mm fiducial seen from one side only (a 60-degree cap), 0.02 mm noise.
        let centre = Vector3::new(12.0, -30.0, 55.0);
        let mut points = Vec::new();
        for i in 1..20 {
            for j in 0..36 {
                let (th, ph) = (
                    1.05 * i as f64 / 20.0,
                    std::f64::consts::TAU * j as f64 / 36.0,
                );
                let noise = 0.02 * ((i * 36 + j) as f64 * 0.618).sin();
                let dir = Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos());
                points.push(Point3::from(centre + (5.0 + noise) * dir));
            }
        }
        let s = fit_sphere(&points).unwrap();
        assert!(
            (Vector3::from(s.centre) - centre).norm() < 0.02,
            "{:?}",
            s.centre
        );
        assert!((s.radius_mm - 5.0).abs() < 0.02);
        assert!(s.rms_mm < 0.02);
    }

    #[test]
    fn too_few_or_coplanar_points_are_refused() {
        let p = |x: f64, y: f64| Point3::new(x, y, 0.0);
        assert_eq!(
            fit_sphere(&[p(0.0, 0.0), p(1.0, 0.0), p(0.0, 1.0)]),
            Err(SphereFitError::TooFewPoints)
        );
        let plane: Vec<_> = (0..30).map(|i| p((i % 6) as f64, (i / 6) as f64)).collect();
        assert_eq!(fit_sphere(&plane), Err(SphereFitError::Degenerate));
    }
}
