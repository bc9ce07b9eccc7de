//! The implant on the cell's fixture: its true pose in the robot base and the touches of its
//! fiducials with the tool, as the localization step records them.
//!
//! The fixture holds the implant with its top (the defect's outward direction) facing the base's
//! +z, the defect centre at [`FIXTURE_MM`], and four fiducial spheres 50 mm from the defect centre
//! in the plane across the outward direction. Each fiducial is touched [`TOUCHES_EACH`] times,
//! each touch with its own draw of the error model's touch error: repeating the touches is what
//! shrinks the localization's share of the error budget most (`tests/benches/seed_comparison.rs`
//! measures it against touching once and against eight fiducials).

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use serde::Serialize;

use crate::error_model::ErrorModel;
use crate::plans::FIXTURE_MM;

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
}
