//! What is wrong with a model file: the reasons a load or a save fails, for every format.

/// Why a model could not be loaded or saved.
#[derive(Debug)]
pub enum MeshErrorKind {
    /// The file could not be read or written.
    Io(std::io::Error),
    /// The extension is not .stl, .ply or .obj.
    UnknownFormat,
    /// The PLY header is not valid.
    BadHeader(String),
    /// The file ends before the data its header or structure announces.
    Truncated(String),
    /// A value in an ASCII file is not a number.
    Parse(String),
    /// A face refers to a vertex that does not exist.
    IndexOutOfRange {
        /// The face.
        face: usize,
        /// The index it holds.
        index: i64,
        /// How many vertices there are.
        vertex_count: usize,
    },
    /// A face has fewer than three vertices.
    BadFace {
        /// The face.
        face: usize,
        /// Its vertex count.
        count: usize,
    },
    /// A vertex coordinate is NaN or infinite.
    NonFinite {
        /// The vertex.
        vertex: usize,
    },
    /// The file has no vertices.
    NoVertices,
    /// The file has no faces but a surface is required.
    NoFaces,
    /// The model is smaller than 1 unit in every direction: almost certainly metres.
    LooksLikeMetres {
        /// Its largest extent in file units.
        extent: f64,
    },
    /// The STL reader refused the file.
    Format(String),
}
