//! PLY reader and writer (Kerf's own: the existing crates build a hash map per element, which is slow
//! for million-face CT models, and report errors without saying where).
//!
//! Reads `ascii`, `binary_little_endian` and `binary_big_endian` 1.0 with any scalar types. From the
//! `vertex` element it takes `x y z` and, when all three are present, `nx ny nz`; from the `face`
//! element the `vertex_indices` (or `vertex_index`) list, fan-triangulating polygons. Every other
//! element and property is read past.

use nalgebra::{Point3, Vector3};

use super::TriMesh;
use super::file_error::MeshErrorKind;

/// A named per-vertex scalar written as a PLY `float` property (e.g. curvature, residual, gap).
pub struct VertexScalar<'a> {
    /// Property name.
    pub name: &'a str,
    /// One value per vertex.
    pub values: &'a [f64],
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar {
        name: String,
        ty: Scalar,
    },
    List {
        name: String,
        count: Scalar,
        item: Scalar,
    },
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Encoding {
    Ascii,
    BinaryLittle,
    BinaryBig,
}

fn bad(msg: impl Into<String>) -> MeshErrorKind {
    MeshErrorKind::BadHeader(msg.into())
}

/// Parses the header; returns the encoding, the elements and the offset of the body.
fn header(bytes: &[u8]) -> Result<(Encoding, Vec<Element>, usize), MeshErrorKind> {
    let end = find(bytes, b"end_header").ok_or_else(|| bad("no end_header line"))?;
    let body = bytes[end..]
        .iter()
        .position(|&b| b == b'\n')
        .map(|i| end + i + 1)
        .ok_or_else(|| bad("end_header is not followed by a newline"))?;
    let text = std::str::from_utf8(&bytes[..end]).map_err(|_| bad("header is not text"))?;
    let mut lines = text.lines().map(str::trim);
    if lines.next() != Some("ply") {
        return Err(bad("file does not start with `ply`"));
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", format, _version] => {
                encoding = Some(match *format {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::BinaryLittle,
                    "binary_big_endian" => Encoding::BinaryBig,
                    other => return Err(bad(format!("unknown format `{other}`"))),
                })
            }
            ["element", name, count] => elements.push(Element {
                name: (*name).to_owned(),
                count: count
                    .parse()
                    .map_err(|_| bad(format!("element {name} has count `{count}`")))?,
                properties: Vec::new(),
            }),
            ["property", "list", count, item, name] => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| bad("property before any element"))?;
                element.properties.push(Property::List {
                    name: (*name).to_owned(),
                    count: Scalar::parse(count)
                        .ok_or_else(|| bad(format!("unknown type `{count}`")))?,
                    item: Scalar::parse(item)
                        .ok_or_else(|| bad(format!("unknown type `{item}`")))?,
                });
            }
            ["property", ty, name] => {
                let element = elements
                    .last_mut()
                    .ok_or_else(|| bad("property before any element"))?;
                element.properties.push(Property::Scalar {
                    name: (*name).to_owned(),
                    ty: Scalar::parse(ty).ok_or_else(|| bad(format!("unknown type `{ty}`")))?,
                });
            }
            _ => return Err(bad(format!("unrecognized line `{line}`"))),
        }
    }
    let encoding = encoding.ok_or_else(|| bad("no format line"))?;
    Ok((encoding, elements, body))
}

fn find(haystack: &[u8], needle: &[u8]) -> Option<usize> {
    haystack.windows(needle.len()).position(|w| w == needle)
}

/// Reads values one at a time from the body in the file's encoding.
trait ValueSource {
    fn next(&mut self, ty: Scalar, what: &dyn Fn() -> String) -> Result<f64, MeshErrorKind>;
}

struct Binary<'a> {
    data: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl ValueSource for Binary<'_> {
    fn next(&mut self, ty: Scalar, what: &dyn Fn() -> String) -> Result<f64, MeshErrorKind> {
        let n = ty.size();
        let b = self
            .data
            .get(self.pos..self.pos + n)
            .ok_or_else(|| MeshErrorKind::Truncated(what()))?;
        self.pos += n;
        let mut a = [0u8; 8];
        a[..n].copy_from_slice(b);
        if self.big_endian {
            a[..n].reverse();
        }
        Ok(match ty {
            Scalar::I8 => f64::from(a[0] as i8),
            Scalar::U8 => f64::from(a[0]),
            Scalar::I16 => f64::from(i16::from_le_bytes([a[0], a[1]])),
            Scalar::U16 => f64::from(u16::from_le_bytes([a[0], a[1]])),
            Scalar::I32 => f64::from(i32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            Scalar::U32 => f64::from(u32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            Scalar::F32 => f64::from(f32::from_le_bytes([a[0], a[1], a[2], a[3]])),
            Scalar::F64 => f64::from_le_bytes(a),
        })
    }
}

struct Ascii<'a> {
    tokens: std::str::SplitAsciiWhitespace<'a>,
}

impl ValueSource for Ascii<'_> {
    fn next(&mut self, _ty: Scalar, what: &dyn Fn() -> String) -> Result<f64, MeshErrorKind> {
        let token = self
            .tokens
            .next()
            .ok_or_else(|| MeshErrorKind::Truncated(what()))?;
        token
            .parse()
            .map_err(|_| MeshErrorKind::Parse(format!("`{token}` is not a number ({})", what())))
    }
}

/// Checks that the body can hold what the header announces, before anything is read or
/// reserved: each element's count times its smallest size on disk (its scalars, and each list's
/// count; an ASCII value takes at least a digit and a separator). A header that announces more
/// (a damaged count, or a file cut short) is refused here, so a count never drives an allocation
/// or a loop beyond the file's own size. An element with no properties and a count has no size
/// and is refused.
fn check_sizes(
    elements: &[Element],
    encoding: Encoding,
    body_len: usize,
) -> Result<(), MeshErrorKind> {
    let value_bytes = |ty: Scalar| match encoding {
        Encoding::Ascii => 2,
        Encoding::BinaryLittle | Encoding::BinaryBig => ty.size(),
    };
    let mut needed: usize = 0;
    for element in elements {
        if element.properties.is_empty() && element.count > 0 {
            return Err(bad(format!("element {} has no properties", element.name)));
        }
        let size: usize = element
            .properties
            .iter()
            .map(|p| match p {
                Property::Scalar { ty, .. } => value_bytes(*ty),
                Property::List { count, .. } => value_bytes(*count),
            })
            .sum();
        needed = element
            .count
            .checked_mul(size)
            .and_then(|n| n.checked_add(needed))
            .filter(|&n| n <= body_len + 1)
            .ok_or_else(|| {
                MeshErrorKind::Truncated(format!(
                    "the header announces {} {} elements of at least {size} bytes each, \
                     but the body has {body_len} bytes",
                    element.count, element.name
                ))
            })?;
    }
    Ok(())
}

/// Reads a PLY file.
pub(super) fn read(bytes: &[u8]) -> Result<TriMesh, MeshErrorKind> {
    read_with_scalar(bytes, None).map(|(mesh, _)| mesh)
}

/// The mesh and, when `scalar` names a vertex property, its value at each vertex (`None` when
/// the file has no such property).
pub(super) fn read_with_scalar(
    bytes: &[u8],
    scalar: Option<&str>,
) -> Result<(TriMesh, Option<Vec<f64>>), MeshErrorKind> {
    let (encoding, elements, body) = header(bytes)?;
    let data = &bytes[body..];
    check_sizes(&elements, encoding, data.len())?;
    match encoding {
        Encoding::Ascii => {
            let text = std::str::from_utf8(data)
                .map_err(|_| MeshErrorKind::Parse("ASCII PLY body is not text".into()))?;
            read_body(
                &elements,
                &mut Ascii {
                    tokens: text.split_ascii_whitespace(),
                },
                scalar,
            )
        }
        Encoding::BinaryLittle | Encoding::BinaryBig => read_body(
            &elements,
            &mut Binary {
                data,
                pos: 0,
                big_endian: encoding == Encoding::BinaryBig,
            },
            scalar,
        ),
    }
}

fn read_body(
    elements: &[Element],
    src: &mut dyn ValueSource,
    scalar: Option<&str>,
) -> Result<(TriMesh, Option<Vec<f64>>), MeshErrorKind> {
    let mut mesh = TriMesh::default();
    let mut vertex_count = None;
    let mut values = None;
    for element in elements {
        match element.name.as_str() {
            "vertex" => {
                values = read_vertices(element, src, &mut mesh, scalar)?;
                vertex_count = Some(element.count);
            }
            "face" => read_faces(element, src, &mut mesh, vertex_count.unwrap_or(usize::MAX))?,
            _ => skip_element(element, src)?,
        }
    }
    Ok((mesh, values))
}

fn scalar_index(element: &Element, name: &str) -> Option<usize> {
    element
        .properties
        .iter()
        .position(|p| matches!(p, Property::Scalar { name: n, .. } if n == name))
}

fn read_vertices(
    element: &Element,
    src: &mut dyn ValueSource,
    mesh: &mut TriMesh,
    scalar: Option<&str>,
) -> Result<Option<Vec<f64>>, MeshErrorKind> {
    let wanted = scalar.and_then(|name| scalar_index(element, name));
    let mut scalars = wanted.map(|_| Vec::with_capacity(element.count));
    let xyz = ["x", "y", "z"].map(|n| scalar_index(element, n));
    let [Some(ix), Some(iy), Some(iz)] = xyz else {
        return Err(bad("vertex element lacks x, y or z"));
    };
    let normal = ["nx", "ny", "nz"].map(|n| scalar_index(element, n));
    let has_normals = normal.iter().all(Option::is_some);
    mesh.vertices.reserve(element.count);
    let mut normals = Vec::new();
    let mut values = vec![0.0; element.properties.len()];
    for v in 0..element.count {
        for (k, p) in element.properties.iter().enumerate() {
            let what = || format!("vertex {v} of {}", element.count);
            values[k] = match p {
                Property::Scalar { ty, .. } => src.next(*ty, &what)?,
                Property::List { count, item, .. } => {
                    let n = src.next(*count, &what)? as usize;
                    for _ in 0..n {
                        src.next(*item, &what)?;
                    }
                    0.0
                }
            };
        }
        mesh.vertices
            .push(Point3::new(values[ix], values[iy], values[iz]));
        if let (Some(k), Some(out)) = (wanted, scalars.as_mut()) {
            out.push(values[k]);
        }
        if let [Some(a), Some(b), Some(c)] = normal {
            normals.push(Vector3::new(values[a], values[b], values[c]));
        }
    }
    if has_normals {
        for n in &mut normals {
            let len = n.norm();
            if len > 0.0 && len.is_finite() {
                *n /= len;
            }
        }
        mesh.normals = Some(normals);
    }
    Ok(scalars)
}

fn read_faces(
    element: &Element,
    src: &mut dyn ValueSource,
    mesh: &mut TriMesh,
    vertex_count: usize,
) -> Result<(), MeshErrorKind> {
    let list = element
        .properties
        .iter()
        .position(|p| matches!(p, Property::List { name, .. } if name == "vertex_indices" || name == "vertex_index"))
        .or_else(|| element.properties.iter().position(|p| matches!(p, Property::List { .. })))
        .ok_or_else(|| bad("face element has no vertex index list"))?;
    mesh.faces.reserve(element.count);
    let mut polygon: Vec<i64> = Vec::new();
    for f in 0..element.count {
        let what = || format!("face {f} of {}", element.count);
        for (k, p) in element.properties.iter().enumerate() {
            match p {
                Property::Scalar { ty, .. } => {
                    src.next(*ty, &what)?;
                }
                Property::List { count, item, .. } => {
                    let n = src.next(*count, &what)?;
                    if !(0.0..=1e6).contains(&n) {
                        return Err(MeshErrorKind::Parse(format!(
                            "face {f} has a list length of {n}"
                        )));
                    }
                    polygon.clear();
                    for _ in 0..n as usize {
                        let index = src.next(*item, &what)?;
                        if k == list && (index.fract() != 0.0 || !index.is_finite()) {
                            return Err(MeshErrorKind::Parse(format!(
                                "face {f} has the vertex index {index}, which is not a whole number"
                            )));
                        }
                        polygon.push(index as i64);
                    }
                    if k != list {
                        continue;
                    }
                    if polygon.len() < 3 {
                        return Err(MeshErrorKind::BadFace {
                            face: f,
                            count: polygon.len(),
                        });
                    }
                    if let Some(&index) = polygon
                        .iter()
                        .find(|&&i| i < 0 || i as u64 >= vertex_count.min(u32::MAX as usize) as u64)
                    {
                        return Err(MeshErrorKind::IndexOutOfRange {
                            face: f,
                            index,
                            vertex_count,
                        });
                    }
                    for i in 1..polygon.len() - 1 {
                        mesh.faces.push([
                            polygon[0] as u32,
                            polygon[i] as u32,
                            polygon[i + 1] as u32,
                        ]);
                    }
                }
            }
        }
    }
    Ok(())
}

fn skip_element(element: &Element, src: &mut dyn ValueSource) -> Result<(), MeshErrorKind> {
    for i in 0..element.count {
        let what = || format!("{} {i} of {}", element.name, element.count);
        for p in &element.properties {
            match p {
                Property::Scalar { ty, .. } => {
                    src.next(*ty, &what)?;
                }
                Property::List { count, item, .. } => {
                    let n = src.next(*count, &what)? as usize;
                    for _ in 0..n {
                        src.next(*item, &what)?;
                    }
                }
            }
        }
    }
    Ok(())
}

/// Encodes a binary little-endian PLY: `double x y z`, one `float` per scalar, `uchar int` faces.
pub(super) fn write(mesh: &TriMesh, scalars: &[VertexScalar<'_>]) -> Vec<u8> {
    let mut out = Vec::with_capacity(
        64 + mesh.vertices.len() * (24 + 4 * scalars.len()) + mesh.faces.len() * 13,
    );
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by kerf (units: mm)\nelement vertex {}\n\
         property double x\nproperty double y\nproperty double z\n",
        mesh.vertices.len()
    );
    for s in scalars {
        header += &format!("property float {}\n", s.name);
    }
    header += &format!(
        "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.faces.len()
    );
    out.extend_from_slice(header.as_bytes());
    for (i, v) in mesh.vertices.iter().enumerate() {
        for c in v.coords.iter() {
            out.extend_from_slice(&c.to_le_bytes());
        }
        for s in scalars {
            let value = s.values.get(i).copied().unwrap_or(f64::NAN) as f32;
            out.extend_from_slice(&value.to_le_bytes());
        }
    }
    for f in &mesh.faces {
        out.push(3);
        for i in f {
            out.extend_from_slice(&(*i as i32).to_le_bytes());
        }
    }
    out
}
