//! Loading and saving meshes: STL (ASCII and binary, via `stl_io`), PLY (ASCII and binary little-
//! and big-endian, any scalar types, extra properties skipped; Kerf's own reader) and OBJ (positions
//! and faces; Kerf's own reader);
//! writing binary PLY (with optional per-vertex scalars) and binary STL.
//!
//! Every loaded model is checked before it is returned: finite coordinates, face indices in range,
//! faces present where the caller needs them, and a size that is plausible in millimetres. A model
//! whose largest extent is below 1 unit is refused as "probably metres", with the hint to pass the
//! unit explicitly.

use std::fmt;
use std::path::{Path, PathBuf};

use nalgebra::Point3;

use super::TriMesh;
pub use super::file_error::MeshErrorKind;
pub use super::ply::VertexScalar;
use super::{obj, ply};

/// Length unit of a model file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Units {
    /// Millimetres (the default and Kerf's internal unit).
    #[default]
    Mm,
    /// Metres: coordinates are multiplied by 1000 on load.
    M,
}

impl Units {
    /// Millimetres per file unit.
    pub fn to_mm(self) -> f64 {
        match self {
            Units::Mm => 1.0,
            Units::M => 1000.0,
        }
    }
}

/// What the caller needs from a model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoadOptions {
    /// The file's unit.
    pub units: Units,
    /// Refuse a file without faces (a point set).
    pub require_faces: bool,
}

impl LoadOptions {
    /// A surface model in millimetres (faces required).
    pub const SURFACE_MM: Self = Self {
        units: Units::Mm,
        require_faces: true,
    };
}

/// A model file that could not be loaded or saved: the file and the reason.
#[derive(Debug)]
pub struct MeshError {
    /// The file.
    pub path: PathBuf,
    /// The reason.
    pub kind: MeshErrorKind,
}

impl fmt::Display for MeshError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let p = self.path.display();
        match &self.kind {
            MeshErrorKind::Io(e) => write!(f, "{p}: {e}"),
            MeshErrorKind::UnknownFormat => {
                write!(f, "{p}: unknown model format; use .stl, .ply or .obj")
            }
            MeshErrorKind::BadHeader(m) => write!(f, "{p}: bad PLY header: {m}"),
            MeshErrorKind::Truncated(m) => {
                write!(f, "{p}: file is truncated ({m}); export or copy it again")
            }
            MeshErrorKind::Parse(m) => write!(f, "{p}: {m}"),
            MeshErrorKind::IndexOutOfRange {
                face,
                index,
                vertex_count,
            } => write!(
                f,
                "{p}: face {face} refers to vertex {index}, but the file has {vertex_count} vertices"
            ),
            MeshErrorKind::BadFace { face, count } => {
                write!(
                    f,
                    "{p}: face {face} has {count} vertices; a face needs at least 3"
                )
            }
            MeshErrorKind::NonFinite { vertex } => write!(
                f,
                "{p}: vertex {vertex} has a NaN or infinite coordinate; repair or re-export the model"
            ),
            MeshErrorKind::NoVertices => write!(f, "{p}: the model has no vertices (empty scan?)"),
            MeshErrorKind::NoFaces => write!(
                f,
                "{p}: the model has no faces, but a surface is needed here; export it as a mesh"
            ),
            MeshErrorKind::LooksLikeMetres { extent } => write!(
                f,
                "{p}: the model is only {extent:.4} units across; it is probably in metres. \
                 Pass its unit explicitly (`--units m`; `--scan-units m` or `--ct-units m` where a command \
                 reads several models); Kerf works in millimetres"
            ),
            MeshErrorKind::Format(m) => write!(f, "{p}: {m}"),
        }
    }
}

impl std::error::Error for MeshError {}

fn error(path: &Path, kind: MeshErrorKind) -> MeshError {
    MeshError {
        path: path.to_owned(),
        kind,
    }
}

/// Smallest plausible largest-extent of a model in millimetres.
const MIN_EXTENT_MM: f64 = 1.0;

/// A model file's format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// PLY, ASCII or binary.
    Ply,
    /// STL, ASCII or binary.
    Stl,
    /// Wavefront OBJ.
    Obj,
}

impl Format {
    /// The format that a path's extension (any case) names, if Kerf reads it.
    pub fn of(path: &Path) -> Option<Format> {
        match path.extension()?.to_str()?.to_ascii_lowercase().as_str() {
            "ply" => Some(Format::Ply),
            "stl" => Some(Format::Stl),
            "obj" => Some(Format::Obj),
            _ => None,
        }
    }
}

/// Loads a model, converts it to millimetres and checks it (see the module documentation).
pub fn load(path: &Path, options: LoadOptions) -> Result<TriMesh, MeshError> {
    let bytes = std::fs::read(path).map_err(|e| error(path, MeshErrorKind::Io(e)))?;
    let format = Format::of(path).ok_or_else(|| error(path, MeshErrorKind::UnknownFormat))?;
    parse(&bytes, format, options).map_err(|kind| error(path, kind))
}

/// Reads a PLY model as [`load`] does, with the per-vertex scalar property `name` (as
/// [`write_ply`] writes one: a gap, a curvature); an error when the file has none.
pub fn load_with_scalar(
    path: &Path,
    options: LoadOptions,
    name: &str,
) -> Result<(TriMesh, Vec<f64>), MeshError> {
    let bytes = std::fs::read(path).map_err(|e| error(path, MeshErrorKind::Io(e)))?;
    let (mesh, values) = ply::read_with_scalar(&bytes, Some(name)).map_err(|k| error(path, k))?;
    let values = values.ok_or_else(|| {
        error(
            path,
            MeshErrorKind::Parse(format!("no vertex property {name:?}")),
        )
    })?;
    Ok((finish(mesh, options).map_err(|k| error(path, k))?, values))
}

/// Reads a model from a file's bytes in `format`, converts it to millimetres and checks it, as
/// [`load`] does (the fuzz target `host/fuzz/fuzz_targets/mesh_file.rs` drives it).
pub fn parse(bytes: &[u8], format: Format, options: LoadOptions) -> Result<TriMesh, MeshErrorKind> {
    let mesh = match format {
        Format::Ply => ply::read(bytes),
        Format::Stl => read_stl(bytes),
        Format::Obj => obj::read(bytes),
    }?;
    finish(mesh, options)
}

/// A model as read, converted to millimetres and checked.
fn finish(mut mesh: TriMesh, options: LoadOptions) -> Result<TriMesh, MeshErrorKind> {
    // Scaled before the check, so that a coordinate the scale overflows is refused too.
    for v in &mut mesh.vertices {
        v.coords *= options.units.to_mm();
    }
    check(&mesh, options.require_faces)?;
    let extent = mesh.bounds().map_or(0.0, |b| b.extent().max());
    if options.units == Units::Mm && extent < MIN_EXTENT_MM {
        return Err(MeshErrorKind::LooksLikeMetres { extent });
    }
    Ok(mesh)
}

/// Finite coordinates, indices in range, faces present if required.
fn check(mesh: &TriMesh, require_faces: bool) -> Result<(), MeshErrorKind> {
    if mesh.vertices.is_empty() {
        return Err(MeshErrorKind::NoVertices);
    }
    if let Some(vertex) = mesh
        .vertices
        .iter()
        .position(|v| !v.coords.iter().all(|c| c.is_finite()))
    {
        return Err(MeshErrorKind::NonFinite { vertex });
    }
    let n = mesh.vertices.len();
    for (face, f) in mesh.faces.iter().enumerate() {
        if let Some(&index) = f.iter().find(|&&i| i as usize >= n) {
            return Err(MeshErrorKind::IndexOutOfRange {
                face,
                index: index.into(),
                vertex_count: n,
            });
        }
    }
    if require_faces && mesh.faces.is_empty() {
        return Err(MeshErrorKind::NoFaces);
    }
    Ok(())
}

fn read_stl(bytes: &[u8]) -> Result<TriMesh, MeshErrorKind> {
    let mut cursor = std::io::Cursor::new(bytes);
    let stl = stl_io::read_stl(&mut cursor).map_err(|e| match e.kind() {
        std::io::ErrorKind::UnexpectedEof => MeshErrorKind::Truncated(format!("STL: {e}")),
        _ => MeshErrorKind::Format(format!("not a valid STL file: {e}")),
    })?;
    let vertices = stl
        .vertices
        .iter()
        .map(|v| Point3::new(v[0].into(), v[1].into(), v[2].into()))
        .collect();
    let faces = stl
        .faces
        .iter()
        .map(|t| t.vertices.map(|i| i as u32))
        .collect();
    Ok(TriMesh::new(vertices, faces))
}

/// Writes a binary little-endian PLY with the mesh's faces and the given per-vertex scalars.
pub fn write_ply(
    path: &Path,
    mesh: &TriMesh,
    scalars: &[VertexScalar<'_>],
) -> Result<(), MeshError> {
    let bytes = ply::write(mesh, scalars);
    std::fs::write(path, bytes).map_err(|e| error(path, MeshErrorKind::Io(e)))
}

/// Writes a binary STL.
pub fn write_stl(path: &Path, mesh: &TriMesh) -> Result<(), MeshError> {
    let triangles: Vec<stl_io::Triangle> = (0..mesh.faces.len())
        .map(|f| {
            let n = mesh.face_normal_scaled(f).normalize();
            stl_io::Triangle {
                normal: stl_io::Normal::new([n.x as f32, n.y as f32, n.z as f32]),
                vertices: mesh
                    .triangle(f)
                    .map(|p| stl_io::Vertex::new([p.x as f32, p.y as f32, p.z as f32])),
            }
        })
        .collect();
    let mut file = std::fs::File::create(path).map_err(|e| error(path, MeshErrorKind::Io(e)))?;
    stl_io::write_stl(&mut file, triangles.iter()).map_err(|e| error(path, MeshErrorKind::Io(e)))
}
