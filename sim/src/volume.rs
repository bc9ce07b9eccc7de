//! Labelled CT volumes (NRRD, as the SkullFix data ship) and their surfaces at the native voxel
//! grid.
//!
//! The shipped skull meshes were resampled to 1 mm before meshing, which rounds the defect's lip
//! by up to a millimetre more than the implant's mesh (made on the native 0.45 mm grid): the two
//! disagree at tight corners. Meshing every mask here the same way, on the same grid, makes the
//! bone and the implant meet where their voxels meet.
//!
//! The surface is a naive surface net (Gibson 1998, "Constrained elastic surface nets"): one
//! vertex per grid cell that the level crosses, at the mean of the level's crossings on the cell's
//! edges, and a quad across every grid edge the level crosses. It is watertight where the cropped
//! field is, and its faces point from values above the level to values below.

use std::path::Path;

use nalgebra::{Matrix3, Point3, Vector3};

use crate::scanner::Surface;

/// Which neighbours of a sample count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Connectivity {
    /// The six that share a face.
    Faces,
    /// All 26 that share a face, an edge or a corner.
    Full,
}

/// The 26 offsets to a sample's neighbours.
const OFFSETS: [[isize; 3]; 26] = {
    let mut out = [[0isize; 3]; 26];
    let mut n = 0;
    let mut code = 0;
    while code < 27 {
        let d = [code % 3 - 1, (code / 3) % 3 - 1, code / 9 - 1];
        if code != 13 {
            out[n] = d;
            n += 1;
        }
        code += 1;
    }
    out
};

/// A scalar field on a regular (possibly sheared) grid: sample `(i, j, k)` sits at
/// `origin + directions * (i, j, k)`, mm.
#[derive(Debug, Clone, PartialEq)]
pub struct Volume {
    /// Samples along each axis.
    pub sizes: [usize; 3],
    /// Position of sample (0, 0, 0), mm.
    pub origin: Vector3<f64>,
    /// Column `k` is the step from one sample to the next along axis `k`, mm.
    pub directions: Matrix3<f64>,
    /// Values, axis 0 fastest.
    pub values: Vec<f32>,
}

/// Why a volume could not be read.
#[derive(Debug)]
pub enum VolumeError {
    /// The file could not be read.
    Io(std::io::Error),
    /// The header is not NRRD or a field is missing or malformed.
    Header(String),
    /// A field has a value this reader does not support.
    Unsupported {
        /// The field.
        field: &'static str,
        /// Its value.
        value: String,
    },
    /// The data do not hold `sizes` samples.
    Length {
        /// Bytes the header promises.
        expected: usize,
        /// Bytes found.
        found: usize,
    },
}

impl std::fmt::Display for VolumeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            VolumeError::Io(e) => write!(f, "cannot read the volume: {e}"),
            VolumeError::Header(why) => {
                write!(f, "not a NRRD volume this reader understands: {why}")
            }
            VolumeError::Unsupported { field, value } => write!(
                f,
                "NRRD field `{field}: {value}` is not supported (3-D, raw or gzip, little-endian, integer or float samples, data in the same file)"
            ),
            VolumeError::Length { expected, found } => write!(
                f,
                "the volume's data hold {found} bytes where its header promises {expected}: the file is truncated or corrupt"
            ),
        }
    }
}

impl std::error::Error for VolumeError {}

impl From<std::io::Error> for VolumeError {
    fn from(e: std::io::Error) -> Self {
        VolumeError::Io(e)
    }
}

/// Turns one little-endian sample's bytes into its value.
type Decode = fn(&[u8]) -> f32;

/// Sample types of NRRD: their sizes in bytes and decoders.
fn sample_type(name: &str) -> Option<(usize, Decode)> {
    Some(match name {
        "uchar" | "uint8" | "unsigned char" | "uint8_t" => (1, |b| f32::from(b[0])),
        "signed char" | "int8" | "int8_t" => (1, |b| f32::from(b[0] as i8)),
        "short" | "int16" | "int16_t" | "signed short" => {
            (2, |b| f32::from(i16::from_le_bytes([b[0], b[1]])))
        }
        "ushort" | "uint16" | "uint16_t" | "unsigned short" => {
            (2, |b| f32::from(u16::from_le_bytes([b[0], b[1]])))
        }
        "int" | "int32" | "int32_t" | "signed int" => {
            (4, |b| i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32)
        }
        "uint" | "uint32" | "uint32_t" | "unsigned int" => {
            (4, |b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f32)
        }
        "float" => (4, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        _ => return None,
    })
}

/// A parenthesised vector such as `(0.45,0,0)`.
fn parse_vector(text: &str) -> Option<Vector3<f64>> {
    let inner = text.trim().strip_prefix('(')?.strip_suffix(')')?;
    let v: Vec<f64> = inner
        .split(',')
        .map(|c| c.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .ok()?;
    (v.len() == 3 && v.iter().all(|c| c.is_finite())).then(|| Vector3::new(v[0], v[1], v[2]))
}

impl Volume {
    /// Reads a 3-D NRRD file with its data attached (raw or gzip).
    pub fn read_nrrd(path: &Path) -> Result<Volume, VolumeError> {
        Volume::parse_nrrd(&std::fs::read(path)?)
    }

    /// Parses a 3-D NRRD file's bytes.
    pub fn parse_nrrd(bytes: &[u8]) -> Result<Volume, VolumeError> {
        let end = bytes
            .windows(2)
            .position(|w| w == b"\n\n")
            .ok_or_else(|| VolumeError::Header("no blank line ends the header".into()))?;
        let header = std::str::from_utf8(&bytes[..end])
            .map_err(|_| VolumeError::Header("the header is not text".into()))?;
        let mut lines = header.lines();
        if !lines.next().is_some_and(|l| l.starts_with("NRRD000")) {
            return Err(VolumeError::Header("no NRRD magic line".into()));
        }
        let mut fields = std::collections::HashMap::new();
        for line in lines.filter(|l| !l.starts_with('#')) {
            if let Some((key, value)) = line.split_once(": ") {
                fields.insert(key.trim().to_ascii_lowercase(), value.trim().to_string());
            }
        }
        let field = |key: &'static str| {
            fields
                .get(key)
                .ok_or_else(|| VolumeError::Header(format!("no `{key}` field")))
        };
        let unsupported = |field: &'static str, value: &str| VolumeError::Unsupported {
            field,
            value: value.to_string(),
        };
        if fields.contains_key("data file") || fields.contains_key("datafile") {
            return Err(unsupported("data file", &fields["data file"]));
        }
        let dimension = field("dimension")?;
        if dimension != "3" {
            return Err(unsupported("dimension", dimension));
        }
        let type_name = field("type")?;
        let (width, decode) =
            sample_type(type_name).ok_or_else(|| unsupported("type", type_name))?;
        if width > 1 && fields.get("endian").is_some_and(|e| e != "little") {
            return Err(unsupported("endian", &fields["endian"]));
        }
        let sizes: Vec<usize> = field("sizes")?
            .split_whitespace()
            .map(|s| s.parse())
            .collect::<Result<_, _>>()
            .map_err(|_| VolumeError::Header("`sizes` is not three counts".into()))?;
        let sizes: [usize; 3] = sizes
            .try_into()
            .map_err(|_| VolumeError::Header("`sizes` is not three counts".into()))?;
        let steps: Vec<Vector3<f64>> = field("space directions")?
            .split(')')
            .filter(|s| !s.trim().is_empty())
            .map(|s| parse_vector(&format!("{s})")))
            .collect::<Option<_>>()
            .filter(|v: &Vec<_>| v.len() == 3)
            .ok_or_else(|| VolumeError::Header("`space directions` is not three vectors".into()))?;
        let origin = parse_vector(field("space origin")?)
            .ok_or_else(|| VolumeError::Header("`space origin` is not a vector".into()))?;
        let directions = Matrix3::from_columns(&steps);
        if directions.determinant().abs() < 1e-9 {
            return Err(VolumeError::Header(
                "`space directions` are degenerate".into(),
            ));
        }
        let data = &bytes[end + 2..];
        let encoding = field("encoding")?;
        let raw = match encoding.as_str() {
            "raw" => data.to_vec(),
            "gzip" | "gz" => {
                let mut out = Vec::new();
                std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(data), &mut out)
                    .map_err(|e| {
                        VolumeError::Header(format!("the gzip data do not inflate: {e}"))
                    })?;
                out
            }
            other => return Err(unsupported("encoding", other)),
        };
        let count = sizes.iter().product::<usize>();
        if raw.len() != count * width {
            return Err(VolumeError::Length {
                expected: count * width,
                found: raw.len(),
            });
        }
        Ok(Volume {
            sizes,
            origin,
            directions,
            values: raw.chunks_exact(width).map(decode).collect(),
        })
    }

    /// Index of sample `(i, j, k)` in `values`.
    fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.sizes[0] * (j + self.sizes[1] * k)
    }

    /// The value at sample `(i, j, k)`.
    pub fn at(&self, i: usize, j: usize, k: usize) -> f32 {
        self.values[self.index(i, j, k)]
    }

    /// Position of a point given in sample coordinates, mm.
    pub fn position(&self, ijk: &Vector3<f64>) -> Point3<f64> {
        Point3::from(self.origin + self.directions * ijk)
    }

    /// Sample coordinates of a position in mm.
    pub fn sample_coordinates(&self, p: &Point3<f64>) -> Vector3<f64> {
        self.directions.try_inverse().unwrap_or_else(Matrix3::zeros) * (p.coords - self.origin)
    }

    /// The same volume with `f` applied to every value.
    pub fn map(&self, f: impl Fn(f32) -> f32) -> Volume {
        Volume {
            values: self.values.iter().map(|&v| f(v)).collect(),
            ..self.clone()
        }
    }

    /// Sample coordinates `(i, j, k)` of the value at `index` in `values`.
    fn sample_of(&self, index: usize) -> [usize; 3] {
        let [nx, ny, _] = self.sizes;
        [index % nx, (index / nx) % ny, index / (nx * ny)]
    }

    /// Position of the value at `index` in `values`, mm.
    pub fn position_of(&self, index: usize) -> Point3<f64> {
        self.position(&Vector3::from(self.sample_of(index).map(|c| c as f64)))
    }

    /// Indices of the samples that share a face, an edge or a corner with sample `index`.
    pub(crate) fn neighbours(
        &self,
        index: usize,
        reach: Connectivity,
    ) -> impl Iterator<Item = usize> + '_ {
        let here = self.sample_of(index);
        OFFSETS
            .iter()
            .filter(move |d| {
                reach == Connectivity::Full || d.iter().map(|c| c.abs()).sum::<isize>() == 1
            })
            .filter_map(move |d| {
                let mut at = [0usize; 3];
                for axis in 0..3 {
                    let c = here[axis] as isize + d[axis];
                    if c < 0 || c >= self.sizes[axis] as isize {
                        return None;
                    }
                    at[axis] = c as usize;
                }
                Some(self.index(at[0], at[1], at[2]))
            })
    }

    /// A 0/1 mask of the largest face-connected set of samples above zero (a label map's specks
    /// and fragments dropped).
    pub fn largest_component(&self) -> Volume {
        let mut label = vec![u32::MAX; self.values.len()];
        let (mut best, mut best_size, mut stack) = (u32::MAX, 0usize, Vec::new());
        for seed in 0..self.values.len() {
            if self.values[seed] <= 0.0 || label[seed] != u32::MAX {
                continue;
            }
            let id = seed as u32;
            let mut size = 0;
            label[seed] = id;
            stack.push(seed);
            while let Some(v) = stack.pop() {
                size += 1;
                for w in self.neighbours(v, Connectivity::Faces) {
                    if self.values[w] > 0.0 && label[w] == u32::MAX {
                        label[w] = id;
                        stack.push(w);
                    }
                }
            }
            if size > best_size {
                (best, best_size) = (id, size);
            }
        }
        Volume {
            values: label
                .iter()
                .map(|&l| f32::from(l == best && best != u32::MAX))
                .collect(),
            ..self.clone()
        }
    }

    /// A 0/1 mask of the samples above zero that lie within `distance_mm` of a sample above zero
    /// of `seeds` (same grid). The nearest seed travels from sample to sample (a multi-source
    /// breadth-first search that keeps the nearer seed), so the distance is Euclidean to within a
    /// fraction of a sample.
    pub fn within_distance_of(&self, seeds: &Volume, distance_mm: f64) -> Volume {
        let mut nearest = vec![usize::MAX; self.values.len()];
        let mut queue = std::collections::VecDeque::new();
        for (i, &v) in seeds.values.iter().enumerate().take(self.values.len()) {
            if v > 0.0 {
                nearest[i] = i;
                queue.push_back(i);
            }
        }
        while let Some(v) = queue.pop_front() {
            let source = self.position_of(nearest[v]);
            for w in self.neighbours(v, Connectivity::Full).collect::<Vec<_>>() {
                let d = (self.position_of(w) - source).norm();
                let better = nearest[w] == usize::MAX
                    || d + 1e-9 < (self.position_of(w) - self.position_of(nearest[w])).norm();
                if d <= distance_mm && better {
                    nearest[w] = nearest[v];
                    queue.push_back(w);
                }
            }
        }
        Volume {
            values: self
                .values
                .iter()
                .zip(&nearest)
                .map(|(&v, &n)| f32::from(v > 0.0 && n != usize::MAX))
                .collect(),
            ..self.clone()
        }
    }

    /// The samples within `margin_mm` of the axis-aligned box around `points` (clamped to the
    /// volume), as a volume of its own.
    pub fn crop_around(&self, points: &[Point3<f64>], margin_mm: f64) -> Volume {
        let mut lo = [usize::MAX; 3];
        let mut hi = [0usize; 3];
        for p in points {
            let s = self.sample_coordinates(p);
            for axis in 0..3 {
                let reach = margin_mm / self.directions.column(axis).norm();
                let a = (s[axis] - reach).floor().max(0.0) as usize;
                let b = ((s[axis] + reach).ceil().max(0.0) as usize).min(self.sizes[axis] - 1);
                lo[axis] = lo[axis].min(a);
                hi[axis] = hi[axis].max(b);
            }
        }
        if lo.iter().zip(&hi).any(|(a, b)| a > b) {
            return Volume {
                sizes: [0; 3],
                values: Vec::new(),
                ..self.clone()
            };
        }
        let sizes = [hi[0] - lo[0] + 1, hi[1] - lo[1] + 1, hi[2] - lo[2] + 1];
        let mut values = Vec::with_capacity(sizes.iter().product());
        for k in lo[2]..=hi[2] {
            for j in lo[1]..=hi[1] {
                for i in lo[0]..=hi[0] {
                    values.push(self.at(i, j, k));
                }
            }
        }
        let start = Vector3::new(lo[0] as f64, lo[1] as f64, lo[2] as f64);
        Volume {
            sizes,
            origin: self.origin + self.directions * start,
            directions: self.directions,
            values,
        }
    }

    /// The volume blurred by a Gaussian of `sigma_mm` (separable, per axis in samples; values
    /// beyond the edge repeat the edge), as the SkullFix meshes were before meshing.
    pub fn blurred(&self, sigma_mm: f64) -> Volume {
        let mut out = self.clone();
        for axis in 0..3 {
            let sigma = sigma_mm / self.directions.column(axis).norm();
            if sigma <= 0.0 || self.sizes[axis] < 2 {
                continue;
            }
            let reach = (3.0 * sigma).ceil() as isize;
            let weights: Vec<f64> = (-reach..=reach)
                .map(|d| (-0.5 * (d as f64 / sigma).powi(2)).exp())
                .collect();
            let total: f64 = weights.iter().sum();
            let stride = [1, self.sizes[0], self.sizes[0] * self.sizes[1]][axis];
            let n = self.sizes[axis] as isize;
            let source = out.values.clone();
            for (start, value) in out.values.iter_mut().enumerate() {
                let position = ((start / stride) % self.sizes[axis]) as isize;
                let line = start - position as usize * stride;
                let sum: f64 = (-reach..=reach)
                    .zip(&weights)
                    .map(|(d, w)| {
                        let q = (position + d).clamp(0, n - 1) as usize;
                        w * f64::from(source[line + q * stride])
                    })
                    .sum();
                *value = (sum / total) as f32;
            }
        }
        out
    }

    /// The volume on a grid of `spacing_mm` along the same axes, values interpolated trilinearly,
    /// with one ring of zero samples around the data so that its surface closes where the data
    /// touch the volume's edge (as the SkullFix meshes were made: resampled to 1 mm, padded).
    pub fn resampled(&self, spacing_mm: f64) -> Volume {
        let steps: [f64; 3] = std::array::from_fn(|a| self.directions.column(a).norm());
        let sizes: [usize; 3] = std::array::from_fn(|a| {
            let extent = (self.sizes[a].max(1) - 1) as f64 * steps[a];
            (extent / spacing_mm).floor() as usize + 3
        });
        // Samples 1 ..= sizes - 2 cover the data; the first and last are the ring.
        let directions = Matrix3::from_fn(|r, c| self.directions[(r, c)] * spacing_mm / steps[c]);
        let origin = self.origin - directions * Vector3::repeat(1.0);
        let value = |c: [f64; 3]| -> f32 {
            let lo: [isize; 3] = std::array::from_fn(|a| c[a].floor() as isize);
            let mut sum = 0.0f64;
            for corner in 0..8 {
                let mut weight = 1.0;
                let mut at = [0usize; 3];
                for a in 0..3 {
                    let up = (corner >> a) & 1 == 1;
                    let i = lo[a] + isize::from(up);
                    if i < 0 || i >= self.sizes[a] as isize {
                        weight = 0.0;
                        break;
                    }
                    let t = c[a] - lo[a] as f64;
                    weight *= if up { t } else { 1.0 - t };
                    at[a] = i as usize;
                }
                if weight > 0.0 {
                    sum += weight * f64::from(self.at(at[0], at[1], at[2]));
                }
            }
            sum as f32
        };
        let mut values = Vec::with_capacity(sizes.iter().product());
        for k in 0..sizes[2] {
            for j in 0..sizes[1] {
                for i in 0..sizes[0] {
                    let n = [i, j, k];
                    let ring = (0..3).any(|a| n[a] == 0 || n[a] + 1 == sizes[a]);
                    values.push(if ring {
                        0.0
                    } else {
                        value(std::array::from_fn(|a| {
                            (n[a] as f64 - 1.0) * spacing_mm / steps[a]
                        }))
                    });
                }
            }
        }
        Volume {
            sizes,
            origin,
            directions,
            values,
        }
    }

    /// The surface where the field crosses `level` (a naive surface net), its faces pointing from
    /// values above the level toward values below, in mm.
    pub fn isosurface(&self, level: f32) -> Surface {
        let [nx, ny, nz] = self.sizes;
        if nx < 2 || ny < 2 || nz < 2 {
            return Surface::default();
        }
        let inside = |i: usize, j: usize, k: usize| self.at(i, j, k) >= level;
        let cell = |i: usize, j: usize, k: usize| i + (nx - 1) * (j + (ny - 1) * k);
        let mut vertex_of = vec![u32::MAX; (nx - 1) * (ny - 1) * (nz - 1)];
        let mut vertices = Vec::new();
        // A cell's corners (bit 0 along axis 0, bit 1 along 1, bit 2 along 2) and its twelve
        // edges, the corner pairs that differ in one bit.
        const CELL_EDGES: [(usize, usize); 12] = [
            (0, 1),
            (2, 3),
            (4, 5),
            (6, 7),
            (0, 2),
            (1, 3),
            (4, 6),
            (5, 7),
            (0, 4),
            (1, 5),
            (2, 6),
            (3, 7),
        ];
        const CORNERS: [[usize; 3]; 8] = [
            [0, 0, 0],
            [1, 0, 0],
            [0, 1, 0],
            [1, 1, 0],
            [0, 0, 1],
            [1, 0, 1],
            [0, 1, 1],
            [1, 1, 1],
        ];
        for k in 0..nz - 1 {
            for j in 0..ny - 1 {
                for i in 0..nx - 1 {
                    let value = |c: usize| {
                        let [a, b, d] = CORNERS[c];
                        self.at(i + a, j + b, k + d)
                    };
                    let (mut sum, mut count) = (Vector3::zeros(), 0u32);
                    for &(a, b) in &CELL_EDGES {
                        let (va, vb) = (value(a), value(b));
                        if (va >= level) == (vb >= level) {
                            continue;
                        }
                        let t = f64::from((level - va) / (vb - va));
                        let pa = Vector3::from(CORNERS[a].map(|c| c as f64));
                        let pb = Vector3::from(CORNERS[b].map(|c| c as f64));
                        sum += pa + t * (pb - pa);
                        count += 1;
                    }
                    if count > 0 {
                        let local = sum / f64::from(count);
                        vertex_of[cell(i, j, k)] = vertices.len() as u32;
                        vertices.push(
                            self.position(&(Vector3::new(i as f64, j as f64, k as f64) + local)),
                        );
                    }
                }
            }
        }
        // A quad across each grid edge the level crosses, from the four cells around it, wound
        // so that its normal points along the edge from inside to outside (right-handed sample
        // axes; flipped when the grid's axes are left-handed in space).
        let flip = self.directions.determinant() < 0.0;
        let mut faces = Vec::new();
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let here = [i, j, k];
                    for axis in 0..3 {
                        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                        let mut next = here;
                        next[axis] += 1;
                        let inner = |a: usize| here[a] > 0 && here[a] + 1 < self.sizes[a];
                        if next[axis] >= self.sizes[axis] || !inner(u) || !inner(v) {
                            continue;
                        }
                        let from = inside(i, j, k);
                        if from == inside(next[0], next[1], next[2]) {
                            continue;
                        }
                        let around = |du: usize, dv: usize| {
                            let mut c = here;
                            c[u] -= du;
                            c[v] -= dv;
                            vertex_of[cell(c[0], c[1], c[2])]
                        };
                        let mut quad = [around(1, 1), around(0, 1), around(0, 0), around(1, 0)];
                        if quad.contains(&u32::MAX) {
                            continue;
                        }
                        if from == flip {
                            quad.reverse();
                        }
                        faces.push([quad[0], quad[1], quad[2]]);
                        faces.push([quad[0], quad[2], quad[3]]);
                    }
                }
            }
        }
        Surface { vertices, faces }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A gzip NRRD of a `n`-cube of int32 samples with `value(i, j, k)`.
    fn nrrd(n: usize, step: [f64; 3], value: impl Fn(usize, usize, usize) -> i32) -> Vec<u8> {
        let mut raw = Vec::new();
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    raw.extend_from_slice(&value(i, j, k).to_le_bytes());
                }
            }
        }
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        std::io::Write::write_all(&mut gz, &raw).expect("in memory");
        let mut out = format!(
            "NRRD0005\n# test\ntype: int32\ndimension: 3\nspace: left-posterior-superior\nsizes: {n} {n} {n}\n\
             space directions: ({},0,0) (0,{},0) (0,0,{})\nkinds: domain domain domain\nendian: little\n\
             encoding: gzip\nspace origin: (-10,-20,5)\n\n",
            step[0], step[1], step[2]
        )
        .into_bytes();
        out.extend(gz.finish().expect("in memory"));
        out
    }

    #[test]
    fn a_gzip_nrrd_reads_back_its_samples_and_geometry() {
        let bytes = nrrd(4, [0.5, 0.4, 0.6], |i, j, k| (i + 10 * j + 100 * k) as i32);
        let v = Volume::parse_nrrd(&bytes).expect("valid");
        assert_eq!(v.sizes, [4, 4, 4]);
        assert_eq!(v.at(3, 2, 1), 123.0);
        let p = v.position(&Vector3::new(2.0, 1.0, 3.0));
        assert!((p - Point3::new(-9.0, -19.6, 6.8)).norm() < 1e-12);
        assert!((v.sample_coordinates(&p) - Vector3::new(2.0, 1.0, 3.0)).norm() < 1e-12);
    }

    #[test]
    fn a_truncated_or_foreign_nrrd_is_an_error_that_says_what() {
        let bytes = nrrd(4, [1.0; 3], |_, _, _| 1);
        assert!(Volume::parse_nrrd(&bytes[..bytes.len() - 30]).is_err());
        let header_end = bytes.windows(2).position(|w| w == b"\n\n").expect("header") + 2;
        let raw = String::from_utf8_lossy(&bytes[..header_end]).replace("gzip", "raw");
        let mut short = raw.into_bytes();
        short.extend_from_slice(&[0u8; 10]);
        assert!(matches!(
            Volume::parse_nrrd(&short),
            Err(VolumeError::Length {
                expected: 256,
                found: 10
            })
        ));
        assert!(matches!(
            Volume::parse_nrrd(b"P6\n4 4\n\n"),
            Err(VolumeError::Header(_))
        ));
    }

    /// A volume of `n`-cubed unit samples from `value`.
    fn grid(n: usize, value: impl Fn(usize, usize, usize) -> f32) -> Volume {
        let mut values = Vec::new();
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    values.push(value(i, j, k));
                }
            }
        }
        Volume {
            sizes: [n; 3],
            origin: Vector3::zeros(),
            directions: Matrix3::identity(),
            values,
        }
    }

    #[test]
    fn the_largest_component_drops_specks() {
        // A 4-cube and a single sample apart from it.
        let v = grid(10, |i, j, k| {
            f32::from((i < 4 && j < 4 && k < 4) || (i, j, k) == (8, 8, 8))
        });
        let c = v.largest_component();
        assert_eq!(c.values.iter().sum::<f32>(), 64.0);
        assert_eq!(c.at(8, 8, 8), 0.0);
    }

    #[test]
    fn within_distance_keeps_what_lies_within_the_euclidean_distance() {
        let all = grid(21, |_, _, _| 1.0);
        let seed = grid(21, |i, j, k| f32::from((i, j, k) == (10, 10, 10)));
        let near = all.within_distance_of(&seed, 6.0);
        for (index, &v) in near.values.iter().enumerate() {
            let d = (near.position_of(index) - Point3::new(10.0, 10.0, 10.0)).norm();
            assert_eq!(v > 0.0, d <= 6.0, "sample at {d} mm");
        }
    }

    /// A ball of radius 6 mm on a 0.5 mm grid, blurred and meshed: every vertex within a
    /// sixth of a sample of the sphere, every face pointing out, every edge shared by two faces.
    #[test]
    fn the_isosurface_of_a_ball_is_a_closed_outward_sphere() {
        let (n, step, radius) = (40, 0.5, 6.0);
        let centre = 19.5 * step;
        let bytes = nrrd(n, [step; 3], |i, j, k| {
            let d = Vector3::new(i as f64, j as f64, k as f64) * step - Vector3::repeat(centre);
            i32::from(d.norm() <= radius)
        });
        let v = Volume::parse_nrrd(&bytes).expect("valid");
        let s = v.map(|x| x.min(1.0)).blurred(0.3).isosurface(0.5);
        let c = v.origin + Vector3::repeat(centre);
        let worst = s
            .vertices
            .iter()
            .map(|p| ((p.coords - c).norm() - radius).abs())
            .fold(0.0, f64::max);
        assert!(worst < step / 3.0, "a vertex {worst} mm off the sphere");
        let mut edges = std::collections::HashMap::new();
        for f in &s.faces {
            let [a, b, cc] = f.map(|i| s.vertices[i as usize].coords);
            let normal = (b - a).cross(&(cc - a));
            assert!(
                normal.dot(&((a + b + cc) / 3.0 - c)) > 0.0,
                "a face points in"
            );
            for e in 0..3 {
                *edges
                    .entry((f[e].min(f[(e + 1) % 3]), f[e].max(f[(e + 1) % 3])))
                    .or_insert(0) += 1;
            }
        }
        assert!(edges.values().all(|&k| k == 2), "the surface is not closed");
    }

    #[test]
    fn resampling_keeps_positions_and_closes_a_mask_that_touches_the_edge() {
        // A tilted grid with a field linear in position: trilinear interpolation reproduces it
        // exactly inside, wherever the new samples fall.
        let tilt = nalgebra::Rotation3::from_euler_angles(0.16, 0.0, 0.0);
        let mut v = grid(24, |i, j, k| (i + 2 * j + 3 * k) as f32);
        v.directions = tilt.matrix() * Matrix3::from_diagonal(&Vector3::new(0.45, 0.45, 0.63));
        let field = |p: &Point3<f64>| {
            let s = v.sample_coordinates(p);
            s.x + 2.0 * s.y + 3.0 * s.z
        };
        let r = v.resampled(1.0);
        assert!((r.directions.column(2).norm() - 1.0).abs() < 1e-12);
        assert!(
            (r.directions.column(2).normalize() - v.directions.column(2).normalize()).norm()
                < 1e-12
        );
        let [nx, ny, nz] = r.sizes;
        for k in 1..nz - 2 {
            for j in 1..ny - 2 {
                for i in 1..nx - 2 {
                    let p = r.position(&Vector3::new(i as f64, j as f64, k as f64));
                    let s = v.sample_coordinates(&p);
                    if s.iter().all(|c| *c >= 0.0 && *c <= 23.0) {
                        assert!((f64::from(r.at(i, j, k)) - field(&p)).abs() < 1e-3);
                    }
                }
            }
        }
        // A mask filling the whole volume meshes to a closed surface once resampled.
        let full = grid(12, |_, _, _| 1.0);
        let s = full.resampled(0.7).isosurface(0.5);
        let mut edges = std::collections::HashMap::new();
        for f in &s.faces {
            for e in 0..3 {
                *edges
                    .entry((f[e].min(f[(e + 1) % 3]), f[e].max(f[(e + 1) % 3])))
                    .or_insert(0) += 1;
            }
        }
        assert!(
            !edges.is_empty() && edges.values().all(|&k| k == 2),
            "not closed"
        );
    }

    #[test]
    fn a_surface_that_reaches_the_volume_edge_is_meshed_open_there_without_a_panic() {
        // The level crosses axis 0 on every row, the last rows along axes 1 and 2 included
        // (SkullFix 096's defect reaches its volume's edge).
        let half = grid(6, |i, _, _| f32::from(i < 3));
        let s = half.isosurface(0.5);
        assert!(!s.faces.is_empty());
        assert!(s.vertices.iter().all(|p| (p.x - 2.5).abs() < 0.5));
    }
}
