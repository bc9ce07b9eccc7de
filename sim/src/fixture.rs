//! The implant on the cell's fixture: its true pose in the robot base and the touches of its
//! fiducials with the tool, as the localization step records them.
//!
//! The fixture holds the implant with its top (the defect's outward direction) facing the base's
//! +z, the defect centre at [`FIXTURE_MM`], and four fiducial spheres 50 mm from the defect centre
//! in the plane across the outward direction. Each fiducial is touched [`TOUCHES_EACH`] times,
//! each touch with its own draw of the error model's touch error: repeating the touches is what
//! shrinks the localization's share of the error budget most (`tests/benches/seed_comparison.rs`
//! measures it against touching once and against eight fiducials). [`robot_held_scan`] is the
//! other way to localize it, measured beside the touches (`tests/benches/localization.rs`): a
//! scan of the implant on the fixture by a scanner the robot holds.

use nalgebra::{Isometry3, Point3, Translation3, Unit, UnitQuaternion, Vector3};
use rand::Rng;
use serde::Serialize;

use crate::error_model::ErrorModel;
use crate::plans::FIXTURE_MM;
use crate::scanner::{self, Scan, ScannerError, ScannerParams, Surface};

/// Fiducials' distance from the defect centre, mm.
const FIDUCIAL_RADIUS_MM: f64 = 50.0;

/// Touches of each fiducial.
pub const TOUCHES_EACH: usize = 3;

/// One fiducial: its centre in the implant frame and where the tool touched it in the base.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Touch {
    /// Its name.
    pub name: String,
    /// Centre in the implant (CT) frame, mm.
    pub implant: [f64; 3],
    /// Touched centre in the robot base, mm.
    pub base: [f64; 3],
}

/// The implant held on the fixture.
#[derive(Debug, Clone, PartialEq)]
pub struct Fixture {
    /// Implant (CT) frame -> robot base: the truth.
    pub implant_to_base: Isometry3<f64>,
    /// The fiducial touches.
    pub touches: Vec<Touch>,
}

/// Two unit vectors across `a` (unit), making a right-handed frame with it.
pub fn across(a: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if a.z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    let u = a.cross(&helper).normalize();
    (u, a.cross(&u))
}

impl Fixture {
    /// The implant whose defect is centred at `defect_centre` facing `outward` (implant frame),
    /// held on the fixture; each of its four fiducials touched [`TOUCHES_EACH`] times with
    /// `errors`' touch error drawn from `rng`.
    pub fn hold(
        defect_centre: &Point3<f64>,
        outward: &Vector3<f64>,
        errors: &ErrorModel,
        rng: &mut impl Rng,
    ) -> Fixture {
        let up = outward.normalize();
        let rotation = UnitQuaternion::rotation_between(&up, &Vector3::z()).unwrap_or_else(|| {
            // Facing straight down: half a turn about x.
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        });
        let at = Point3::from(FIXTURE_MM);
        let implant_to_base =
            Translation3::from(at.coords - rotation * defect_centre.coords) * rotation;
        let (u, v) = across(&up);
        let touches = (0..4)
            .flat_map(|k| std::iter::repeat_n(k, TOUCHES_EACH))
            .map(|k| {
                let phi = std::f64::consts::FRAC_PI_2 * f64::from(k) + 0.4;
                let centre = defect_centre + FIDUCIAL_RADIUS_MM * (phi.cos() * u + phi.sin() * v);
                let touched = implant_to_base * centre + errors.touch(rng);
                Touch {
                    name: format!("F{}", k + 1),
                    implant: centre.coords.into(),
                    base: touched.coords.into(),
                }
            })
            .collect();
        Fixture {
            implant_to_base: Isometry3::from_parts(
                implant_to_base.translation,
                implant_to_base.rotation,
            ),
            touches,
        }
    }
}

/// A scan of the implant on the fixture by a scanner the robot holds, in the robot base: what the
/// scanner sees of `implant` (implant frame) aimed at `defect_centre` from along `outward`, with
/// `errors`' scan noise, placed in the base through the true `implant_to_base` and the scanner's
/// calibration offset (one draw of [`ErrorModel::scanner_offset`] for the whole scan). The scan's
/// `ct_to_scan` is the implant -> base transform its points carry.
pub fn robot_held_scan(
    implant: &Surface,
    implant_to_base: &Isometry3<f64>,
    defect_centre: &Point3<f64>,
    outward: &Vector3<f64>,
    errors: &ErrorModel,
    rng: &mut impl Rng,
) -> Result<Scan, ScannerError> {
    let params = ScannerParams {
        seed: rng.random(),
        noise_mm: errors.scan_noise_mm,
        max_rotation_deg: 0.0,
        max_translation_mm: 0.0,
        ..ScannerParams::default()
    };
    let view = Unit::new_normalize(*outward);
    let seen = scanner::scan(implant, &Surface::default(), defect_centre, &view, &params)?;
    let carried = Translation3::from(errors.scanner_offset(rng)) * implant_to_base;
    let to_base = carried * seen.ct_to_scan.inverse();
    Ok(Scan {
        vertices: seen.vertices.iter().map(|p| to_base * p).collect(),
        faces: seen.faces,
        ct_to_scan: carried,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_fixture_puts_the_defect_centre_at_the_fixture_point_facing_up() {
        let centre = Point3::new(10.0, -40.0, 60.0);
        let outward = Vector3::new(0.2, -0.6, 0.77).normalize();
        let exact = ErrorModel {
            touch_sigma_mm: 0.0,
            ..ErrorModel::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let f = Fixture::hold(&centre, &outward, &exact, &mut rng);
        let at = f.implant_to_base * centre;
        assert!((at - Point3::from(FIXTURE_MM)).norm() < 1e-9, "{at}");
        assert!((f.implant_to_base * outward - Vector3::z()).norm() < 1e-12);
        assert_eq!(f.touches.len(), 4 * TOUCHES_EACH);
        for t in &f.touches {
            let base = f.implant_to_base * Point3::from(t.implant);
            assert!((base - Point3::from(t.base)).norm() < 1e-9);
            assert!((Point3::from(t.implant) - centre).norm() - FIDUCIAL_RADIUS_MM < 1e-9);
        }
    }

    /// A flat square of side 80 mm at z = 0 (implant frame), facing +z.
    fn plate() -> Surface {
        let h = 40.0;
        Surface {
            vertices: vec![
                Point3::new(-h, -h, 0.0),
                Point3::new(h, -h, 0.0),
                Point3::new(h, h, 0.0),
                Point3::new(-h, h, 0.0),
            ],
            faces: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    #[test]
    fn a_robot_held_scan_lies_on_the_implant_in_the_base_off_by_the_scanners_calibration() {
        let truth = Isometry3::new(
            Vector3::new(550.0, -20.0, 150.0),
            Vector3::new(0.1, -0.3, 0.2),
        );
        let exact = ErrorModel {
            scan_noise_mm: 0.0,
            scanner_calibration_mm: 0.0,
            ..ErrorModel::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let centre = Point3::origin();
        let scan = robot_held_scan(&plate(), &truth, &centre, &Vector3::z(), &exact, &mut rng)
            .expect("the plate is seen");
        assert!(scan.vertices.len() > 1000, "{} points", scan.vertices.len());
        // Each point on the plate where the truth puts it, but the scanner's sparse outliers.
        let heights = |scan: &Scan| -> Vec<f64> {
            scan.vertices
                .iter()
                .map(|p| (truth.inverse() * p).z)
                .collect()
        };
        let off_plate =
            |heights: &[f64], at: f64| heights.iter().filter(|z| (*z - at).abs() > 1e-9).count();
        let h = heights(&scan);
        assert!(
            off_plate(&h, 0.0) * 500 <= h.len(),
            "{} off",
            off_plate(&h, 0.0)
        );
        // With the scanner's calibration off, every point is carried by the same offset.
        let off = ErrorModel {
            scan_noise_mm: 0.0,
            ..ErrorModel::default()
        };
        let scan = robot_held_scan(&plate(), &truth, &centre, &Vector3::z(), &off, &mut rng)
            .expect("the plate is seen");
        let shift = (scan.ct_to_scan * truth.inverse()).translation.vector;
        assert!(
            (shift.norm() - off.scanner_calibration_mm).abs() < 1e-9,
            "{shift}"
        );
        let lift = (truth.inverse().rotation * shift).z;
        let h = heights(&scan);
        assert!(
            off_plate(&h, lift) * 500 <= h.len(),
            "{} off",
            off_plate(&h, lift)
        );
    }
}
