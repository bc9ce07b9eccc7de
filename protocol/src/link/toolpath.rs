//! The toolpath point codec: quantization, delta coding in chunks, and the plan digest.
//!
//! **Quantization.** Positions are integers of [`POSITION_QUANTUM_MM`] (1 µm): each coordinate is
//! reproduced within half a quantum (0.5 µm). Tool axes are unit vectors in octahedral coordinates
//! quantized to 16 bits each ([`AXIS_SCALE`]): the angular error stays below 0.003 degree (the bound
//! asserted by the property tests is [`AXIS_MAX_ERROR_DEG`]).
//!
//! **Chunk coding.** Within a chunk, each of the five integers (x, y, z, u, v) is predicted from the two
//! previous points by linear extrapolation (`2 p[i-1] - p[i-2]`; the first point absolute, the second
//! relative to the first), and the residual is written as a zigzag LEB128 varint; the flags follow as
//! one byte. On a smooth contour sampled at constant spacing the residuals are a few micrometres, so a
//! point costs about six bytes. The first point of every chunk is absolute, so a chunk decodes on its
//! own and a lost chunk is simply resent.
//!
//! **Digest.** [`PlanDigest`] is SHA-256 over a domain tag, the plan id, the point count, the postcard
//! bytes of the [`PlanParameters`] and every quantized point in order: both ends compute it from
//! integers, so it is exact, and it binds the unauthenticated header and chunks to the authenticated
//! commit.

use heapless::Vec;
use serde::de::{self, SeqAccess, Visitor};
use serde::ser::SerializeSeq;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use sha2::{Digest as _, Sha256};

use super::message::{CHUNK_DATA_MAX, Digest, PlanParameters, ToolpathChunk};

/// Position quantum in millimetres: 1 µm.
pub const POSITION_QUANTUM_MM: f64 = 0.001;
/// Octahedral axis coordinates are scaled to this integer range (±).
pub const AXIS_SCALE: f64 = 32767.0;
/// Bound on the angular error of a quantized axis, degrees (what the tests assert).
pub const AXIS_MAX_ERROR_DEG: f64 = 0.005;
/// Longest coded point: five varints of at most ten bytes and a flags byte.
pub const MAX_POINT_RECORD_LEN: usize = 5 * 10 + 1;

/// Per-point flags, a bit set ([`bitflags`]): `bits()` is the byte on the wire and in the
/// digest. A byte with bits outside the defined flags decodes as it is (`from_bits_retain`), so
/// that the validator can refuse it by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct PointFlags(u8);

bitflags::bitflags! {
    impl PointFlags: u8 {
        /// The cutter is in material: the spindle must be at speed.
        const CUTTING = 1 << 0;
        /// Lead-in move from off the part onto the contour.
        const LEAD_IN = 1 << 1;
        /// Lead-out move from the contour off the part.
        const LEAD_OUT = 1 << 2;
        /// First point of a depth pass.
        const PASS_START = 1 << 3;
        /// First point of a new stretch: the tool gets there by a transfer over the plan's safe
        /// plane (up the previous point's axis, across, down this point's axis), not along a
        /// segment from the previous point.
        const TRANSFER = 1 << 4;
    }
}

/// Longest flag name, bytes.
const FLAG_NAME_LEN: usize = 16;

/// In a human-readable format (a plan file's JSON) the flags are the list of their names
/// (`["CUTTING", "PASS_START"]`); elsewhere the byte.
impl Serialize for PointFlags {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        if !s.is_human_readable() {
            return s.serialize_u8(self.bits());
        }
        let mut seq = s.serialize_seq(Some(self.iter_names().count()))?;
        for (name, _) in self.iter_names() {
            seq.serialize_element(name)?;
        }
        seq.end()
    }
}

impl<'de> Deserialize<'de> for PointFlags {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Flags;
        impl<'de> Visitor<'de> for Flags {
            type Value = PointFlags;
            fn expecting(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str("point flags: a list of their names, or the flag byte")
            }
            fn visit_u64<E: de::Error>(self, n: u64) -> Result<PointFlags, E> {
                u8::try_from(n)
                    .map(PointFlags::from_bits_retain)
                    .map_err(|_| E::invalid_value(de::Unexpected::Unsigned(n), &self))
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<PointFlags, A::Error> {
                let mut flags = PointFlags::empty();
                while let Some(name) = seq.next_element::<heapless::String<FLAG_NAME_LEN>>()? {
                    let flag = PointFlags::from_name(&name).ok_or_else(|| {
                        de::Error::invalid_value(de::Unexpected::Str(&name), &"a point flag's name")
                    })?;
                    flags.insert(flag);
                }
                Ok(flags)
            }
        }
        if d.is_human_readable() {
            d.deserialize_any(Flags)
        } else {
            d.deserialize_u8(Flags)
        }
    }
}

/// A toolpath point as the planner computes it: position in mm, unit tool axis, flags. A plan
/// file holds its points as these.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ToolpathPoint {
    /// Position in mm.
    pub position_mm: [f64; 3],
    /// Unit tool axis.
    pub axis: [f64; 3],
    /// Flags.
    pub flags: PointFlags,
}

/// A toolpath point as it travels and is stored: integers only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct QuantizedPoint {
    /// Position in units of [`POSITION_QUANTUM_MM`].
    pub position: [i32; 3],
    /// Octahedral axis coordinates scaled by [`AXIS_SCALE`].
    pub axis: [i16; 2],
    /// Flags.
    pub flags: PointFlags,
}

/// Why a point could not be quantized.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QuantizeError {
    /// A coordinate or axis component is NaN or infinite.
    NonFinite,
    /// A coordinate is beyond ±2 km (the i32 range of 1 µm quanta).
    OutOfRange,
    /// The axis has (near) zero length.
    ZeroAxis,
}

impl core::fmt::Display for QuantizeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            QuantizeError::NonFinite => "toolpath point has a NaN or infinite value",
            QuantizeError::OutOfRange => "toolpath coordinate beyond the codec range (±2,147 m)",
            QuantizeError::ZeroAxis => "toolpath tool axis has zero length",
        })
    }
}

fn sign(v: f64) -> f64 {
    if v < 0.0 { -1.0 } else { 1.0 }
}

/// Maps a unit vector to octahedral coordinates in [-1, 1]².
fn octahedral_encode(a: [f64; 3]) -> [f64; 2] {
    let l1 = libm::fabs(a[0]) + libm::fabs(a[1]) + libm::fabs(a[2]);
    let (x, y) = (a[0] / l1, a[1] / l1);
    if a[2] >= 0.0 {
        [x, y]
    } else {
        [
            (1.0 - libm::fabs(y)) * sign(x),
            (1.0 - libm::fabs(x)) * sign(y),
        ]
    }
}

/// Maps octahedral coordinates back to a unit vector.
fn octahedral_decode(p: [f64; 2]) -> [f64; 3] {
    let (mut x, mut y) = (p[0], p[1]);
    let z = 1.0 - libm::fabs(x) - libm::fabs(y);
    if z < 0.0 {
        let (ox, oy) = (x, y);
        x = (1.0 - libm::fabs(oy)) * sign(ox);
        y = (1.0 - libm::fabs(ox)) * sign(oy);
    }
    let n = libm::sqrt(x * x + y * y + z * z);
    [x / n, y / n, z / n]
}

impl ToolpathPoint {
    /// Quantizes the point for the wire.
    pub fn quantize(&self) -> Result<QuantizedPoint, QuantizeError> {
        if !self
            .position_mm
            .iter()
            .chain(&self.axis)
            .all(|v| v.is_finite())
        {
            return Err(QuantizeError::NonFinite);
        }
        let mut position = [0i32; 3];
        for (q, &mm) in position.iter_mut().zip(&self.position_mm) {
            let units = libm::round(mm / POSITION_QUANTUM_MM);
            if units.abs() > f64::from(i32::MAX) {
                return Err(QuantizeError::OutOfRange);
            }
            *q = units as i32;
        }
        let norm = libm::sqrt(self.axis.iter().map(|a| a * a).sum::<f64>());
        if norm < 1e-9 {
            return Err(QuantizeError::ZeroAxis);
        }
        let oct = octahedral_encode(self.axis.map(|a| a / norm));
        let axis = oct.map(|c| libm::round(c * AXIS_SCALE) as i16);
        Ok(QuantizedPoint {
            position,
            axis,
            flags: self.flags,
        })
    }
}

impl QuantizedPoint {
    /// The point in mm with a unit axis.
    pub fn dequantize(&self) -> ToolpathPoint {
        ToolpathPoint {
            position_mm: self.position.map(|q| f64::from(q) * POSITION_QUANTUM_MM),
            axis: octahedral_decode(self.axis.map(|c| f64::from(c) / AXIS_SCALE)),
            flags: self.flags,
        }
    }

    fn components(&self) -> [i64; 5] {
        [
            self.position[0].into(),
            self.position[1].into(),
            self.position[2].into(),
            self.axis[0].into(),
            self.axis[1].into(),
        ]
    }

    fn from_components(c: [i64; 5], flags: u8) -> Option<Self> {
        Some(Self {
            position: [
                i32::try_from(c[0]).ok()?,
                i32::try_from(c[1]).ok()?,
                i32::try_from(c[2]).ok()?,
            ],
            axis: [i16::try_from(c[3]).ok()?, i16::try_from(c[4]).ok()?],
            flags: PointFlags::from_bits_retain(flags),
        })
    }

    /// The point's bytes as they enter the digest: x, y, z (i32 LE), u, v (i16 LE), flags.
    fn digest_bytes(&self) -> [u8; 17] {
        let mut b = [0u8; 17];
        for (i, p) in self.position.iter().enumerate() {
            b[4 * i..4 * i + 4].copy_from_slice(&p.to_le_bytes());
        }
        b[12..14].copy_from_slice(&self.axis[0].to_le_bytes());
        b[14..16].copy_from_slice(&self.axis[1].to_le_bytes());
        b[16] = self.flags.bits();
        b
    }
}

/// The second-order predictor shared by encoder and decoder.
#[derive(Default)]
struct Predictor {
    previous: [[i64; 5]; 2],
    seen: usize,
}

impl Predictor {
    fn predict(&self) -> [i64; 5] {
        let [p1, p2] = self.previous;
        core::array::from_fn(|k| match self.seen {
            0 => 0,
            1 => p1[k],
            _ => 2 * p1[k] - p2[k],
        })
    }

    fn push(&mut self, c: [i64; 5]) {
        self.previous = [c, self.previous[0]];
        self.seen += 1;
    }
}

fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

fn unzigzag(v: u64) -> i64 {
    ((v >> 1) as i64) ^ -((v & 1) as i64)
}

fn put_varint(out: &mut [u8; MAX_POINT_RECORD_LEN], len: &mut usize, mut v: u64) {
    loop {
        let byte = (v & 0x7f) as u8;
        v >>= 7;
        out[*len] = if v == 0 { byte } else { byte | 0x80 };
        *len += 1;
        if v == 0 {
            return;
        }
    }
}

/// Splits quantized points into chunks of at most `max_data` coded bytes each.
pub struct ChunkEncoder<'a> {
    plan_id: u32,
    points: &'a [QuantizedPoint],
    next: usize,
    max_data: usize,
}

impl<'a> ChunkEncoder<'a> {
    /// An encoder over the whole plan; `max_data` is clamped to
    /// [`MAX_POINT_RECORD_LEN`]..=[`CHUNK_DATA_MAX`] (smaller chunks survive noisy lines better).
    pub fn new(plan_id: u32, points: &'a [QuantizedPoint], max_data: usize) -> Self {
        Self {
            plan_id,
            points,
            next: 0,
            max_data: max_data.clamp(MAX_POINT_RECORD_LEN, CHUNK_DATA_MAX),
        }
    }
}

impl ChunkEncoder<'_> {
    /// Goes on from point `first_index` (again, when a chunk from there has to be resent in
    /// smaller pieces) with chunks of at most `max_data` bytes (clamped as in
    /// [`ChunkEncoder::new`]).
    pub fn continue_from(&mut self, first_index: usize, max_data: usize) {
        self.next = first_index.min(self.points.len());
        self.max_data = max_data.clamp(MAX_POINT_RECORD_LEN, CHUNK_DATA_MAX);
    }
}

impl Iterator for ChunkEncoder<'_> {
    type Item = ToolpathChunk;

    fn next(&mut self) -> Option<ToolpathChunk> {
        if self.next >= self.points.len() {
            return None;
        }
        let first_index = self.next;
        let mut data: Vec<u8, CHUNK_DATA_MAX> = Vec::new();
        let mut predictor = Predictor::default();
        while let Some(point) = self.points.get(self.next) {
            let c = point.components();
            let prediction = predictor.predict();
            let mut record = [0u8; MAX_POINT_RECORD_LEN];
            let mut len = 0;
            for k in 0..5 {
                put_varint(&mut record, &mut len, zigzag(c[k] - prediction[k]));
            }
            record[len] = point.flags.bits();
            len += 1;
            let full = data.len() + len > self.max_data
                || self.next - first_index == usize::from(u16::MAX);
            if full || data.extend_from_slice(&record[..len]).is_err() {
                break;
            }
            predictor.push(c);
            self.next += 1;
        }
        Some(ToolpathChunk {
            plan_id: self.plan_id,
            first_index: first_index as u32,
            point_count: (self.next - first_index) as u16,
            data,
        })
    }
}

/// Why a chunk's data did not decode to its declared points.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ChunkError {
    /// The data ends before the declared number of points.
    Truncated,
    /// Bytes remain after the declared number of points.
    TrailingBytes,
    /// A varint is longer than ten bytes or a value leaves its integer range.
    Overflow,
}

/// Decodes the points of one chunk, in order; after the last point, checks nothing is left over.
pub struct ChunkDecoder<'a> {
    data: &'a [u8],
    remaining: u16,
    predictor: Predictor,
    failed: bool,
}

impl<'a> ChunkDecoder<'a> {
    /// A decoder over a chunk's data.
    pub fn new(chunk: &'a ToolpathChunk) -> Self {
        Self {
            data: &chunk.data,
            remaining: chunk.point_count,
            predictor: Predictor::default(),
            failed: false,
        }
    }

    fn varint(&mut self) -> Result<u64, ChunkError> {
        let mut value = 0u64;
        for i in 0..10 {
            let (&byte, rest) = self.data.split_first().ok_or(ChunkError::Truncated)?;
            self.data = rest;
            if i == 9 && byte > 1 {
                return Err(ChunkError::Overflow);
            }
            value |= u64::from(byte & 0x7f) << (7 * i);
            if byte & 0x80 == 0 {
                return Ok(value);
            }
        }
        Err(ChunkError::Overflow)
    }

    fn point(&mut self) -> Result<QuantizedPoint, ChunkError> {
        let prediction = self.predictor.predict();
        let mut c = [0i64; 5];
        for k in 0..5 {
            let residual = unzigzag(self.varint()?);
            c[k] = prediction[k]
                .checked_add(residual)
                .ok_or(ChunkError::Overflow)?;
        }
        let (&flags, rest) = self.data.split_first().ok_or(ChunkError::Truncated)?;
        self.data = rest;
        let point = QuantizedPoint::from_components(c, flags).ok_or(ChunkError::Overflow)?;
        self.predictor.push(c);
        Ok(point)
    }
}

impl Iterator for ChunkDecoder<'_> {
    type Item = Result<QuantizedPoint, ChunkError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        if self.remaining == 0 {
            if self.data.is_empty() {
                return None;
            }
            self.failed = true;
            return Some(Err(ChunkError::TrailingBytes));
        }
        self.remaining -= 1;
        let point = self.point();
        self.failed = point.is_err();
        Some(point)
    }
}

/// Incremental SHA-256 digest of a plan (parameters and quantized points).
pub struct PlanDigest(Sha256);

/// Domain-separation tag of the plan digest.
const PLAN_DIGEST_DOMAIN: &[u8] = b"kerf-plan-v1";

impl PlanDigest {
    /// Starts a digest for a plan.
    pub fn new(plan_id: u32, point_count: u32, parameters: &PlanParameters) -> Self {
        let mut sha = Sha256::new();
        sha.update(PLAN_DIGEST_DOMAIN);
        sha.update(plan_id.to_le_bytes());
        sha.update(point_count.to_le_bytes());
        let mut buf =
            [0u8; <PlanParameters as postcard::experimental::max_size::MaxSize>::POSTCARD_MAX_SIZE];
        // Serializing fixed-size plain data into a buffer of its maximum size cannot fail.
        if let Ok(bytes) = postcard::to_slice(parameters, &mut buf) {
            sha.update(bytes);
        }
        Self(sha)
    }

    /// Adds the next point.
    pub fn update(&mut self, point: &QuantizedPoint) {
        self.0.update(point.digest_bytes());
    }

    /// The digest.
    pub fn finish(self) -> Digest {
        self.0.finalize().into()
    }

    /// The digest of a whole plan at once.
    pub fn of_plan(plan_id: u32, parameters: &PlanParameters, points: &[QuantizedPoint]) -> Digest {
        let mut digest = Self::new(plan_id, points.len() as u32, parameters);
        points.iter().for_each(|p| digest.update(p));
        digest.finish()
    }
}
