//! Mesh files: every format and encoding the planner reads, the files it writes, and each kind of
//! bad input with its own error.

use kerf_host::mesh::TriMesh;
use kerf_host::mesh::io::{
    LoadOptions, MeshErrorKind, Units, VertexScalar, load, write_ply, write_stl,
};
use nalgebra::Point3;
use std::path::{Path, PathBuf};

fn tetrahedron(scale: f64) -> TriMesh {
    let v = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ]
    .map(|p| Point3::new(p[0] * scale, p[1] * scale, p[2] * scale));
    TriMesh::new(v.to_vec(), vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn kind(path: &Path, options: LoadOptions) -> MeshErrorKind {
    load(path, options).unwrap_err().kind
}

const SURFACE: LoadOptions = LoadOptions::SURFACE_MM;
const POINTS: LoadOptions = LoadOptions {
    units: Units::Mm,
    require_faces: false,
};

#[test]
fn binary_ply_written_by_kerf_reads_back_exactly_with_scalars() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = tetrahedron(37.123456789);
    let path = dir.path().join("t.ply");
    let h = [0.5, -0.25, 1.0, 2.0];
    write_ply(
        &path,
        &mesh,
        &[VertexScalar {
            name: "curvature",
            values: &h,
        }],
    )
    .unwrap();
    let back = load(&path, SURFACE).unwrap();
    assert_eq!(back.vertices, mesh.vertices, "double precision round trip");
    assert_eq!(back.faces, mesh.faces);
    let header = String::from_utf8_lossy(&std::fs::read(&path).unwrap()[..300]).to_string();
    assert!(header.contains("property float curvature"));
}

#[test]
fn ascii_ply_with_normals_colours_extra_properties_and_quads() {
    let dir = tempfile::tempdir().unwrap();
    let text = "ply\r\nformat ascii 1.0\r\ncomment from a scanner\r\nelement vertex 4\r\n\
        property float x\r\nproperty float y\r\nproperty float z\r\nproperty float nx\r\nproperty float ny\r\nproperty float nz\r\n\
        property uchar red\r\nproperty uchar green\r\nproperty uchar blue\r\nproperty float confidence\r\n\
        element face 1\r\nproperty list uchar int vertex_indices\r\nproperty uchar flags\r\nelement camera 1\r\nproperty float fov\r\nend_header\r\n\
        0 0 0 0 0 2 255 0 0 0.9\r\n10 0 0 0 0 1 0 255 0 0.8\r\n10 10 0 0 0 1 0 0 255 0.7\r\n0 10 0 0 0 1 9 9 9 0.6\r\n\
        4 0 1 2 3 7\r\n45.0\r\n";
    let m = load(&write(dir.path(), "a.ply", text.as_bytes()), SURFACE).unwrap();
    assert_eq!(m.vertices.len(), 4);
    assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3]], "quad fan-triangulated");
    let n = m.normals.unwrap();
    assert!((n[0].z - 1.0).abs() < 1e-12, "normals normalized");
}

fn binary_ply(big_endian: bool, double: bool) -> Vec<u8> {
    let format = if big_endian {
        "binary_big_endian"
    } else {
        "binary_little_endian"
    };
    let ty = if double { "double" } else { "float" };
    let mut out = format!(
        "ply\nformat {format} 1.0\nelement vertex 4\nproperty {ty} x\nproperty {ty} y\nproperty {ty} z\nproperty ushort quality\n\
         element face 4\nproperty list uchar uint vertex_indices\nend_header\n"
    )
    .into_bytes();
    let t = tetrahedron(20.0);
    for v in &t.vertices {
        for c in v.coords.iter() {
            if double {
                out.extend(if big_endian {
                    c.to_be_bytes()
                } else {
                    c.to_le_bytes()
                });
            } else {
                let c = *c as f32;
                out.extend(if big_endian {
                    c.to_be_bytes()
                } else {
                    c.to_le_bytes()
                });
            }
        }
        out.extend(if big_endian {
            7u16.to_be_bytes()
        } else {
            7u16.to_le_bytes()
        });
    }
    for f in &t.faces {
        out.push(3);
        for i in f {
            out.extend(if big_endian {
                i.to_be_bytes()
            } else {
                i.to_le_bytes()
            });
        }
    }
    out
}

#[test]
fn binary_ply_in_both_byte_orders_and_precisions() {
    let dir = tempfile::tempdir().unwrap();
    for (be, double) in [(false, false), (false, true), (true, false), (true, true)] {
        let m = load(
            &write(dir.path(), "b.ply", &binary_ply(be, double)),
            SURFACE,
        )
        .unwrap();
        assert_eq!(
            m.vertices,
            tetrahedron(20.0).vertices,
            "be {be} double {double}"
        );
        assert_eq!(m.faces, tetrahedron(20.0).faces);
    }
}

#[test]
fn stl_binary_written_by_kerf_and_ascii_from_elsewhere() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.stl");
    write_stl(&path, &tetrahedron(30.0)).unwrap();
    let m = load(&path, SURFACE).unwrap();
    assert_eq!(m.faces.len(), 4);
    assert_eq!(m.vertices.len(), 4, "shared corners are merged on read");
    let ascii = "solid t\nfacet normal 0 0 -1\nouter loop\nvertex 0 0 0\nvertex 0 25 0\nvertex 25 0 0\nendloop\nendfacet\nendsolid t\n";
    let m = load(&write(dir.path(), "a.stl", ascii.as_bytes()), SURFACE).unwrap();
    assert_eq!(m.faces.len(), 1);
    assert!(m.vertices.contains(&Point3::new(0.0, 25.0, 0.0)));
}

#[test]
fn obj_with_polygons_and_negative_indices() {
    let dir = tempfile::tempdir().unwrap();
    let obj = "# scanner export\nv 0 0 0\nv 40 0 0\nv 40 40 0\nv 0 40 0\nvn 0 0 1\nf 1//1 2//1 3//1 4//1\nv 0 0 40\nf -1 -4 -5\n";
    let m = load(&write(dir.path(), "s.obj", obj.as_bytes()), SURFACE).unwrap();
    assert_eq!(m.vertices.len(), 5);
    assert_eq!(m.faces.len(), 3);
}

#[test]
fn truncated_binary_ply_names_what_is_missing() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = binary_ply(false, false);
    let cut = write(dir.path(), "cut.ply", &bytes[..bytes.len() - 5]);
    match kind(&cut, SURFACE) {
        MeshErrorKind::Truncated(what) => assert!(what.contains("face 3"), "{what}"),
        other => panic!("{other:?}"),
    }
    let err = load(&cut, SURFACE).unwrap_err().to_string();
    assert!(
        err.contains("cut.ply") && err.contains("truncated"),
        "{err}"
    );
}

#[test]
fn bad_headers_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    for (name, text) in [
        ("nomagic.ply", "plx\nformat ascii 1.0\nend_header\n"),
        ("noformat.ply", "ply\nelement vertex 0\nend_header\n"),
        (
            "badtype.ply",
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n0\n",
        ),
        ("noend.ply", "ply\nformat ascii 1.0\nelement vertex 1\n"),
        (
            "noxyz.ply",
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float u\nend_header\n1\n",
        ),
    ] {
        let k = kind(&write(dir.path(), name, text.as_bytes()), SURFACE);
        assert!(matches!(k, MeshErrorKind::BadHeader(_)), "{name}: {k:?}");
    }
}

/// Regression (a mesh fuzz target input): a header's element count must not drive
/// `Vec::reserve` (a 100-byte file announcing 10^15 vertices would abort the planner on a failed
/// allocation) nor a loop (an element with no properties and a huge count would run for hours):
/// the counts are checked against the body's size before anything is read.
#[test]
fn a_ply_header_announcing_more_than_its_body_holds_is_refused_before_reading() {
    let dir = tempfile::tempdir().unwrap();
    let xyz = "property float x\nproperty float y\nproperty float z\n";
    let mut huge = format!(
        "ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000000\n{xyz}end_header\n"
    )
    .into_bytes();
    huge.extend_from_slice(&[0; 12]);
    match kind(&write(dir.path(), "huge.ply", &huge), SURFACE) {
        MeshErrorKind::Truncated(what) => {
            assert!(what.contains("1000000000000000 vertex"), "{what}")
        }
        other => panic!("{other:?}"),
    }
    // A count whose size overflows the address space.
    let overflow = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\n{xyz}end_header\n0 0 0\n",
        usize::MAX / 2
    );
    let k = kind(
        &write(dir.path(), "overflow.ply", overflow.as_bytes()),
        SURFACE,
    );
    assert!(matches!(k, MeshErrorKind::Truncated(_)), "{k:?}");
    let empty = format!(
        "ply\nformat ascii 1.0\nelement vertex 3\n{xyz}element junk 1000000000000\nend_header\n0 0 0\n1 0 0\n0 1 0\n"
    );
    let k = kind(&write(dir.path(), "junk.ply", empty.as_bytes()), SURFACE);
    assert!(matches!(k, MeshErrorKind::BadHeader(_)), "{k:?}");
}

/// Regression (a mesh fuzz target input): an ASCII face index `1.5` or `nan` is refused, not cast
/// to a vertex number (1, or 0 for NaN).
#[test]
fn a_face_index_that_is_not_a_whole_number_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    // Another list of the face may hold fractions (MeshLab's texture coordinates).
    let uv = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
        element face 1\nproperty list uchar int vertex_indices\nproperty list uchar float texcoord\nend_header\n\
        0 0 0\n10 0 0\n0 10 0\n3 0 1 2 6 0.5 0.5 1 0 0 1\n";
    let m = load(&write(dir.path(), "uv.ply", uv.as_bytes()), SURFACE).unwrap();
    assert_eq!(m.faces, vec![[0, 1, 2]]);
    for index in ["1.5", "nan"] {
        let text = format!(
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
             element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n10 0 0\n0 10 0\n3 0 {index} 2\n"
        );
        match kind(&write(dir.path(), "frac.ply", text.as_bytes()), SURFACE) {
            MeshErrorKind::Parse(what) => assert!(what.contains("face 0"), "{index}: {what}"),
            other => panic!("{index}: {other:?}"),
        }
    }
}

/// Regression (a mesh fuzz target input): an OBJ face with a texture index near `usize::MAX`
/// (which overflows a general OBJ crate's bounds check) is an error naming its line; Kerf's own
/// reader takes the positions only.
#[test]
fn an_obj_face_with_a_huge_texture_index_loads_and_bad_vertex_indices_name_their_line() {
    let dir = tempfile::tempdir().unwrap();
    let obj = "v 0 0 0\nv 40 0 0\nv 0 40 0\nvt 0 0\nf 1/18446744073709551615 2/1 3/1\n";
    let m = load(&write(dir.path(), "t.obj", obj.as_bytes()), SURFACE).unwrap();
    assert_eq!(m.faces, vec![[0, 1, 2]]);
    for (face, needle) in [
        ("f 0 1 2", "index 0 "),
        ("f 1 x 2", "`x`"),
        ("f 1 2", "has 2 vertices"),
        ("f -1 -2 -4", "index -4 "),
        ("f 1 2 4", "index 4 "),
    ] {
        let text = format!("v 0 0 0\nv 40 0 0\nv 0 40 0\n{face}\n");
        match kind(&write(dir.path(), "bad.obj", text.as_bytes()), SURFACE) {
            MeshErrorKind::Parse(what) => {
                assert!(what.contains("line 4") && what.contains(needle), "{what}")
            }
            other => panic!("{face}: {other:?}"),
        }
    }
}

#[test]
fn face_index_out_of_range_is_refused_with_the_face() {
    let dir = tempfile::tempdir().unwrap();
    let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
        element face 2\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n10 0 0\n0 10 0\n3 0 1 2\n3 0 1 3\n";
    match kind(&write(dir.path(), "oob.ply", text.as_bytes()), SURFACE) {
        MeshErrorKind::IndexOutOfRange {
            face: 1,
            index: 3,
            vertex_count: 3,
        } => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn nan_and_infinite_coordinates_are_refused_with_the_vertex() {
    let dir = tempfile::tempdir().unwrap();
    for (value, name) in [("nan", "nan.ply"), ("inf", "inf.ply")] {
        let text = format!(
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
             element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n10 {value} 0\n0 10 0\n3 0 1 2\n"
        );
        let k = kind(&write(dir.path(), name, text.as_bytes()), SURFACE);
        assert!(
            matches!(k, MeshErrorKind::NonFinite { vertex: 1 }),
            "{name}: {k:?}"
        );
    }
}

#[test]
fn empty_scan_and_point_set_where_a_surface_is_needed() {
    let dir = tempfile::tempdir().unwrap();
    let empty = "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    let k = kind(&write(dir.path(), "empty.ply", empty.as_bytes()), POINTS);
    assert!(matches!(k, MeshErrorKind::NoVertices), "{k:?}");
    let points = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n50 0 0\n";
    let path = write(dir.path(), "points.ply", points.as_bytes());
    assert!(matches!(kind(&path, SURFACE), MeshErrorKind::NoFaces));
    assert_eq!(load(&path, POINTS).unwrap().vertices.len(), 2);
}

#[test]
fn a_model_in_metres_is_refused_unless_the_unit_is_given() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("metres.stl");
    write_stl(&path, &tetrahedron(0.18)).unwrap(); // a 180 mm skull written in metres
    let err = load(&path, SURFACE).unwrap_err();
    assert!(matches!(err.kind, MeshErrorKind::LooksLikeMetres { .. }));
    assert!(err.to_string().contains("--units m"), "{err}");
    let mm = load(
        &path,
        LoadOptions {
            units: Units::M,
            require_faces: true,
        },
    )
    .unwrap();
    let extent = mm.bounds().unwrap().extent().max();
    assert!((extent - 180.0).abs() < 1e-3, "{extent}");
}

#[test]
fn unknown_extension_and_missing_file() {
    let dir = tempfile::tempdir().unwrap();
    assert!(matches!(
        kind(&write(dir.path(), "m.vtk", b"x"), SURFACE),
        MeshErrorKind::UnknownFormat
    ));
    assert!(matches!(
        kind(&dir.path().join("none.ply"), SURFACE),
        MeshErrorKind::Io(_)
    ));
}

#[test]
fn the_real_skullfix_mesh_loads() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/skulls/skullfix_000_defective_skull_1mm.ply");
    let m = load(&path, SURFACE).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        (m.vertices.len(), m.faces.len()),
        (266_086, 532_492),
        "counts from SOURCES.md"
    );
    let e = m.bounds().unwrap().extent();
    assert!(
        (e.x - 134.9).abs() < 0.2 && (e.y - 176.2).abs() < 0.2 && (e.z - 146.9).abs() < 0.2,
        "{e:?}"
    );
    assert!(m.signed_volume() > 0.0, "outward wound");
}
