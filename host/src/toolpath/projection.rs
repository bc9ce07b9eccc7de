//! Projection onto the implant's top surface: the exact closest point on the triangles (parry's
//! BVH), among the faces that look up along the contour plane's normal, so that a point is never
//! pulled onto the implant's side walls or underside.

use nalgebra::{Point3, Vector3};
use parry3d_f64::query::PointQueryWithLocation;
use parry3d_f64::shape::TriMesh as ParryMesh;

use crate::mesh::TriMesh;

/// The implant's top surface, indexed for closest-point queries.
pub struct TopSurface {
    mesh: ParryMesh,
    normals: Vec<Vector3<f64>>,
}

/// Why the top surface could not be built.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NoTopSurface(pub String);

impl std::fmt::Display for NoTopSurface {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "the implant has no usable top surface: {}", self.0)
    }
}

impl std::error::Error for NoTopSurface {}

/// A point on the top surface with the unit normal of its triangle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    /// The point, mm.
    pub point: Point3<f64>,
    /// Unit outward normal of the triangle it lies on.
    pub normal: Vector3<f64>,
}

impl TopSurface {
    /// The faces of `implant` whose outward normal is within 75 degrees of `up`.
    pub fn new(implant: &TriMesh, up: &Vector3<f64>) -> Result<Self, NoTopSurface> {
        let up = up
            .try_normalize(0.0)
            .ok_or_else(|| NoTopSurface("zero up direction".into()))?;
        let cos_max = 75f64.to_radians().cos();
        let (faces, normals): (Vec<[u32; 3]>, Vec<Vector3<f64>>) = (0..implant.faces.len())
            .filter_map(|f| {
                let n = implant.face_normal_scaled(f).try_normalize(0.0)?;
                (n.dot(&up) >= cos_max).then_some((implant.faces[f], n))
            })
            .unzip();
        if faces.is_empty() {
            return Err(NoTopSurface(
                "no face looks up along the contour normal".into(),
            ));
        }
        let mesh = ParryMesh::new(implant.vertices.clone(), faces)
            .map_err(|e| NoTopSurface(e.to_string()))?;
        Ok(Self { mesh, normals })
    }

    /// The closest point of the top surface to `p`.
    pub fn project(&self, p: &Point3<f64>) -> SurfacePoint {
        let (projection, (face, _)) = self.mesh.project_local_point_and_get_location(p, false);
        SurfacePoint {
            point: projection.point,
            normal: self.normals[face as usize % self.normals.len()],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::test_shapes::uv_sphere;

    #[test]
    fn points_land_on_the_top_triangles_not_the_nearest_vertex() {
        // A shell: outer sphere 80 mm, inner 77 mm (inverted); its top is the outer cap.
        let outer = uv_sphere(80.0, 90, 180);
        let inner = uv_sphere(77.0, 90, 180);
        let offset = outer.vertices.len() as u32;
        let mut shell = outer.clone();
        shell.vertices.extend(inner.vertices.iter().copied());
        shell.faces.extend(
            inner
                .faces
                .iter()
                .map(|f| [f[0] + offset, f[2] + offset, f[1] + offset]),
        );
        let top = TopSurface::new(&shell, &Vector3::z()).unwrap();
        for (x, y, z) in [
            (10.0, 5.0, 79.0),
            (-20.0, 30.0, 72.0),
            (15.0, -25.0, 76.5),
            (3.0, 2.0, 81.0),
        ] {
            let p = Point3::new(x, y, z);
            let s = top.project(&p);
            let r = s.point.coords.norm();
            // On the outer sphere up to its chords (edge about 2.8 mm: sag below 0.013 mm).
            assert!(r <= 80.0 + 1e-9 && r > 80.0 - 0.02, "{p:?} -> radius {r}");
            assert!(s.normal.dot(&s.point.coords.normalize()) > 0.999);
            // Closer than any vertex: the projection is on the triangle, not a vertex.
            let nearest_vertex = shell
                .vertices
                .iter()
                .map(|v| (v - p).norm())
                .fold(f64::INFINITY, f64::min);
            assert!((s.point - p).norm() <= nearest_vertex + 1e-12);
        }
        assert!(TopSurface::new(&shell, &Vector3::zeros()).is_err());
    }
}
