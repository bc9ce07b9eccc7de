//! The `mesh_file` fuzz target's body, shared with the corpus replay test
//! (`host/tests/fuzz_corpus.rs`): the first byte picks the format (PLY, STL, OBJ), the rest is the
//! file, read as a surface in millimetres and as a point set in metres. A file is refused with an
//! error or accepted as a model that passed every check: no panic, no abort, no hang.

use kerf_host::mesh::io::{Format, LoadOptions, Units, parse};

/// Reads `data` as a model file; panics where an accepted model breaks a check.
pub fn drive(data: &[u8]) {
    let Some((&selector, file)) = data.split_first() else {
        return;
    };
    let format = [Format::Ply, Format::Stl, Format::Obj][usize::from(selector % 3)];
    let in_metres = LoadOptions {
        units: Units::M,
        require_faces: false,
    };
    for options in [LoadOptions::SURFACE_MM, in_metres] {
        if let Ok(mesh) = parse(file, format, options) {
            let count = mesh.vertices.len();
            assert!(count > 0);
            assert!(
                mesh.vertices
                    .iter()
                    .all(|v| v.coords.iter().all(|c| c.is_finite()))
            );
            assert!(mesh.faces.iter().flatten().all(|&i| (i as usize) < count));
            assert!(!options.require_faces || !mesh.faces.is_empty());
        }
    }
}
