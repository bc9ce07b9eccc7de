//! Coordinate frames and rigid transforms that carry them in their type.
//!
//! `Rigid<Scan, Ct>` maps points given in the scan frame to the CT frame (`p_ct = T * p_scan`).
//! Composition checks the frames at compile time: `Rigid<Ct, Base> * Rigid<Scan, Ct>` is a
//! `Rigid<Scan, Base>`, and the wrong order does not compile. All lengths are millimetres.

use nalgebra::{Isometry3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;
use std::fmt;
use std::marker::PhantomData;

/// A named coordinate frame.
pub trait Frame: Copy + Default + fmt::Debug {
    /// The frame's name as written in reports.
    const NAME: &'static str;
}

macro_rules! frames {
    ($($(#[$doc:meta])* $name:ident),+ $(,)?) => {
        $(
            $(#[$doc])*
            #[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
            pub struct $name;
            impl Frame for $name {
                const NAME: &'static str = stringify!($name);
            }
        )+
    };
}

frames!(
    /// The handheld scanner's frame (the defect scan).
    Scan,
    /// A first scan of a two-scan chain, with fiducial spheres on the drape.
    DrapeScan,
    /// The preoperative CT model's frame.
    Ct,
    /// The implant model's frame (the CT frame after implant design).
    Implant,
    /// The robot base frame, in which toolpaths are streamed.
    Base,
    /// The robot flange.
    Flange,
    /// The tool centre point.
    Tcp,
);

/// A rigid transform mapping points in frame `From` to frame `To`.
pub struct Rigid<From: Frame, To: Frame> {
    iso: Isometry3<f64>,
    frames: PhantomData<(From, To)>,
}

impl<F: Frame, T: Frame> Clone for Rigid<F, T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<F: Frame, T: Frame> Copy for Rigid<F, T> {}

impl<F: Frame, T: Frame> fmt::Debug for Rigid<F, T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Rigid<{} -> {}>({})", F::NAME, T::NAME, self.iso)
    }
}

impl<F: Frame, T: Frame> PartialEq for Rigid<F, T> {
    fn eq(&self, other: &Self) -> bool {
        self.iso == other.iso
    }
}

impl<F: Frame, T: Frame> Rigid<F, T> {
    /// The identity (the two frames coincide).
    pub fn identity() -> Self {
        Self::from_isometry(Isometry3::identity())
    }

    /// A transform from an isometry.
    pub fn from_isometry(iso: Isometry3<f64>) -> Self {
        Self {
            iso,
            frames: PhantomData,
        }
    }

    /// A transform from a rotation and a translation (mm): `p_to = R p_from + t`.
    pub fn from_parts(rotation: Rotation3<f64>, translation: Vector3<f64>) -> Self {
        Self::from_isometry(Isometry3::from_parts(
            Translation3::from(translation),
            UnitQuaternion::from_rotation_matrix(&rotation),
        ))
    }

    /// A transform from a homogeneous 4x4 matrix; `None` unless its upper 3x3 is a rotation
    /// (orthonormal, determinant +1, within 1e-6) and its last row is `0 0 0 1`.
    pub fn from_matrix(m: &Matrix4<f64>) -> Option<Self> {
        let r = m.fixed_view::<3, 3>(0, 0).into_owned();
        let orthonormal = (r.transpose() * r - nalgebra::Matrix3::identity()).amax() < 1e-6;
        let bottom = (m.fixed_view::<1, 4>(3, 0) - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0))
            .amax()
            < 1e-12;
        if !(orthonormal
            && bottom
            && (r.determinant() - 1.0).abs() < 1e-6
            && m.iter().all(|v| v.is_finite()))
        {
            return None;
        }
        let rotation = Rotation3::from_matrix_unchecked(r);
        Some(Self::from_parts(
            Rotation3::from_matrix(rotation.matrix()),
            m.fixed_view::<3, 1>(0, 3).into_owned(),
        ))
    }

    /// The isometry.
    pub fn isometry(&self) -> &Isometry3<f64> {
        &self.iso
    }

    /// The homogeneous 4x4 matrix.
    pub fn matrix(&self) -> Matrix4<f64> {
        self.iso.to_homogeneous()
    }

    /// Maps a point from `From` to `To`.
    pub fn apply(&self, p: &Point3<f64>) -> Point3<f64> {
        self.iso.transform_point(p)
    }

    /// Maps a direction from `From` to `To` (rotation only).
    pub fn apply_vector(&self, v: &Vector3<f64>) -> Vector3<f64> {
        self.iso.transform_vector(v)
    }

    /// The inverse transform, from `To` back to `From`.
    pub fn inverse(&self) -> Rigid<T, F> {
        Rigid::from_isometry(self.iso.inverse())
    }

    /// Rotation angle of `self * other⁻¹` in degrees and translation distance in mm: how far apart
    /// two estimates of the same transform are (translation measured at the frame origin).
    pub fn difference(&self, other: &Self) -> (f64, f64) {
        let d = self.iso * other.iso.inverse();
        (
            d.rotation.angle().to_degrees(),
            (self.iso.translation.vector - other.iso.translation.vector).norm(),
        )
    }

    /// The transform a record holds, when it maps `F` -> `T` and is rigid (see
    /// [`Rigid::from_matrix`]); the inverse of [`Rigid::record`].
    pub fn from_record(record: &TransformRecord) -> Option<Self> {
        if record.from != F::NAME || record.to != T::NAME {
            return None;
        }
        Self::from_matrix(&Matrix4::from_fn(|i, j| record.matrix[i][j]))
    }

    /// Serializable form with frame names.
    pub fn record(&self) -> TransformRecord {
        let m = self.matrix();
        TransformRecord {
            from: F::NAME.to_owned(),
            to: T::NAME.to_owned(),
            matrix: std::array::from_fn(|i| std::array::from_fn(|j| m[(i, j)])),
        }
    }
}

impl<A: Frame, B: Frame, C: Frame> std::ops::Mul<Rigid<A, B>> for Rigid<B, C> {
    type Output = Rigid<A, C>;

    fn mul(self, rhs: Rigid<A, B>) -> Rigid<A, C> {
        Rigid::from_isometry(self.iso * rhs.iso)
    }
}

/// A transform as written to JSON: frames by name and the row-major homogeneous matrix.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct TransformRecord {
    /// The frame points come from.
    pub from: String,
    /// The frame points go to.
    pub to: String,
    /// Row-major 4x4 matrix, mm.
    pub matrix: [[f64; 4]; 4],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn composition_and_inverse_map_points_consistently() {
        let a: Rigid<Scan, Ct> = Rigid::from_parts(
            Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3),
            Vector3::new(1.0, 2.0, 3.0),
        );
        let b: Rigid<Ct, Base> = Rigid::from_parts(
            Rotation3::from_axis_angle(&Vector3::x_axis(), -1.1),
            Vector3::new(-5.0, 0.5, 9.0),
        );
        let p = Point3::new(10.0, -4.0, 7.5);
        let ab: Rigid<Scan, Base> = b * a;
        assert!((ab.apply(&p) - b.apply(&a.apply(&p))).norm() < 1e-12);
        assert!((a.inverse().apply(&a.apply(&p)) - p).norm() < 1e-12);
        let (deg, mm) = a.difference(&a);
        assert!(deg < 1e-9 && mm < 1e-12);
        assert_eq!(ab.record().from, "Scan");
        assert_eq!(ab.record().to, "Base");
    }

    #[test]
    fn a_record_reads_back_as_its_transform_between_its_frames_only() {
        let t = Rigid::<Scan, Ct>::from_parts(
            Rotation3::from_euler_angles(0.4, -0.2, 1.3),
            Vector3::new(10.0, -20.0, 5.0),
        );
        let back = Rigid::<Scan, Ct>::from_record(&t.record()).unwrap();
        let (deg, mm) = back.difference(&t);
        assert!(deg < 1e-9 && mm < 1e-9, "{deg} deg {mm} mm");
        assert!(Rigid::<Ct, Scan>::from_record(&t.record()).is_none());
        assert!(Rigid::<Scan, Base>::from_record(&t.record()).is_none());
    }

    #[test]
    fn matrix_that_is_not_a_rotation_is_refused() {
        let mut m = Matrix4::identity();
        m[(0, 0)] = -1.0; // a reflection
        assert!(Rigid::<Scan, Ct>::from_matrix(&m).is_none());
        let mut m = Matrix4::identity();
        m[(0, 0)] = 1.01; // a scale
        assert!(Rigid::<Scan, Ct>::from_matrix(&m).is_none());
        let mut m = Matrix4::identity();
        m[(0, 3)] = f64::NAN;
        assert!(Rigid::<Scan, Ct>::from_matrix(&m).is_none());
        let t = Rigid::<Scan, Ct>::from_parts(
            Rotation3::from_euler_angles(0.1, 0.2, 0.3),
            Vector3::new(1.0, 2.0, 3.0),
        );
        let back = Rigid::<Scan, Ct>::from_matrix(&t.matrix()).unwrap();
        assert!(back.difference(&t).0 < 1e-9);
    }
}
