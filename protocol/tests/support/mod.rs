//! Realistic toolpaths for tests and benchmarks: a closed cranial-defect contour on a skull-like sphere.

#![allow(dead_code)]

use kerf_protocol::link::toolpath::{PointFlags, ToolpathPoint};
use kerf_protocol::link::{CoordinateFrame, LengthUnit, PlanParameters, SafePlane, ToolSpec};

/// A closed contour of `n` points spaced `spacing_mm` apart on a sphere of radius 90 mm (a skull's
/// curvature), lobed like a real defect outline, with the tool axis tilted `bevel_deg` from the
/// surface normal toward the contour centre (the seed's bevel rule), varying slowly along the path.
pub fn defect_contour(n: usize, spacing_mm: f64, bevel_deg: f64) -> Vec<ToolpathPoint> {
    let sphere_r = 90.0;
    // Outline r(theta) in the tangent plane; scale so that the perimeter is n * spacing.
    let shape = |t: f64| 1.0 + 0.12 * (3.0 * t).cos() + 0.05 * (5.0 * t + 0.7).sin();
    let fine = 20_000;
    let raw: Vec<[f64; 2]> = (0..fine)
        .map(|i| {
            let t = i as f64 / fine as f64 * std::f64::consts::TAU;
            [shape(t) * t.cos(), shape(t) * t.sin()]
        })
        .collect();
    let perimeter: f64 = (0..fine).map(|i| dist2(raw[i], raw[(i + 1) % fine])).sum();
    let scale = n as f64 * spacing_mm / perimeter;
    // Resample at equal arc length.
    let mut out = Vec::with_capacity(n);
    let mut acc = 0.0;
    let mut j = 0;
    for k in 0..n {
        let target = k as f64 * spacing_mm / scale;
        while acc + dist2(raw[j], raw[(j + 1) % fine]) < target {
            acc += dist2(raw[j], raw[(j + 1) % fine]);
            j += 1;
        }
        let seg = dist2(raw[j], raw[(j + 1) % fine]);
        let f = (target - acc) / seg;
        let a = raw[j];
        let b = raw[(j + 1) % fine];
        let (x, y) = (
            (a[0] + f * (b[0] - a[0])) * scale,
            (a[1] + f * (b[1] - a[1])) * scale,
        );
        // Lift onto the sphere centred below the contour centre; the robot base is 600 mm away.
        let z = (sphere_r * sphere_r - x * x - y * y).sqrt() - sphere_r;
        let normal = normalize([x, y, z + sphere_r]);
        let to_centre = normalize([-x, -y, 0.0]);
        let tilt = bevel_deg.to_radians();
        let axis = normalize([
            normal[0] * tilt.cos() + to_centre[0] * tilt.sin(),
            normal[1] * tilt.cos() + to_centre[1] * tilt.sin(),
            normal[2] * tilt.cos() + to_centre[2] * tilt.sin(),
        ]);
        out.push(ToolpathPoint {
            position_mm: [600.0 + x, -150.0 + y, 250.0 + z],
            axis,
            flags: PointFlags::CUTTING
                | if k == 0 {
                    PointFlags::PASS_START
                } else {
                    PointFlags::empty()
                },
        });
    }
    out
}

fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// The unit vector along `v`.
pub fn normalize(v: [f64; 3]) -> [f64; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [v[0] / n, v[1] / n, v[2] / n]
}

/// Angle between two unit vectors in degrees (robust near zero).
pub fn angle_deg(a: [f64; 3], b: [f64; 3]) -> f64 {
    let cross = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    let s = (cross[0].powi(2) + cross[1].powi(2) + cross[2].powi(2)).sqrt();
    let c = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    s.atan2(c).to_degrees()
}

/// Cutting parameters of a typical plan (the golden vectors use these).
pub fn sample_parameters() -> PlanParameters {
    PlanParameters {
        frame: CoordinateFrame::Base,
        unit: LengthUnit::Millimetre,
        cutter_radius_mm: 1.5,
        cut_depth_mm: 3.0,
        passes: 2,
        bevel_deg: 20.0,
        feed_mm_s: 4.0,
        spindle_rpm: 30_000,
        safe_plane: SafePlane {
            normal: [0.0, 0.0, 1.0],
            height_mm: 180.0,
        },
        tool: ToolSpec {
            id: 1,
            tip_mm: [0.0, 0.0, 150.0],
        },
    }
}
