//! The implant on its fixture as the benches hold it, its fiducial touches and the error models
//! they are drawn from: shared by the six-specimen comparison and the localization measurement,
//! so both localize the same way.

use kerf_host::calibration::fiducials::FiducialTouch;
use kerf_host::frames::{Base, Implant, Rigid};
use kerf_sim::error_model::ErrorModel;
use nalgebra::{Point3, Rotation3, Vector3};
use rand::Rng;

/// The cell's error models: `kerf_sim::error_model::ErrorModel`'s defaults, or the JSON file
/// `KERF_ERRORS` names; printed.
pub fn error_models() -> ErrorModel {
    let errors = match std::env::var_os("KERF_ERRORS") {
        Some(path) => {
            ErrorModel::from_json(std::path::Path::new(&path)).unwrap_or_else(|e| panic!("{e}"))
        }
        None => ErrorModel::default(),
    };
    println!("error models: {errors:?}");
    errors
}

/// How the implant is localized on its fixture.
#[derive(Debug, Clone, Copy)]
pub struct Localizing {
    /// Fiducials on the fixture, evenly around the defect 50 mm from its centre.
    pub fiducials: usize,
    /// Touches of each (each with its own touch error).
    pub touches_each: usize,
}

/// The fiducial options measured (the cell's own is the second), in the order of the documented
/// tables' rows (`kerf_tests::documented::SEED_LOCALIZATION`).
pub const LOCALIZING: [Localizing; 3] = [
    Localizing {
        fiducials: 4,
        touches_each: 1,
    },
    Localizing {
        fiducials: 4,
        touches_each: 3,
    },
    Localizing {
        fiducials: 8,
        touches_each: 1,
    },
];

/// Specimen `k`'s true pose on the fixture, implant -> robot base.
pub fn fixture_pose(k: usize) -> Rigid<Implant, Base> {
    Rigid::from_parts(
        Rotation3::from_euler_angles(0.05 * k as f64, -0.1, 0.3),
        Vector3::new(550.0, 20.0 * k as f64 - 50.0, 150.0),
    )
}

/// The touches of `localizing`'s fiducials about the defect centre `c` (implant frame, its
/// direction from the origin the defect's outward direction), the implant at `truth`, each
/// touch with one draw of `errors`' touch error.
pub fn touches(
    truth: &Rigid<Implant, Base>,
    c: &Point3<f64>,
    localizing: Localizing,
    errors: &ErrorModel,
    rng: &mut impl Rng,
) -> Vec<FiducialTouch> {
    let (u, v) = {
        let a = c.coords.normalize();
        let u = a.cross(&Vector3::z()).normalize();
        (u, a.cross(&u))
    };
    (0..localizing.fiducials)
        .flat_map(|i| (0..localizing.touches_each).map(move |_| i))
        .map(|i| {
            let phi = std::f64::consts::TAU * i as f64 / localizing.fiducials as f64 + 0.4;
            let centre = c + 50.0 * (phi.cos() * u + phi.sin() * v);
            let touched = truth.apply(&centre) + errors.touch(rng);
            FiducialTouch {
                name: format!("F{i}"),
                implant: centre.coords.into(),
                base: touched.coords.into(),
            }
        })
        .collect()
}
