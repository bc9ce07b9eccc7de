//! Protocol-buffer wire primitives for exactly what FRI needs: varints, fixed64, length-delimited
//! fields; a field iterator for decoding and a [`Sink`] for encoding (one pass to size, one to write).

use super::FriError;

/// Wire types of protocol buffers (proto2) that FRI uses.
const WIRE_VARINT: u8 = 0;
const WIRE_FIXED64: u8 = 1;
const WIRE_LEN: u8 = 2;
const WIRE_FIXED32: u8 = 5;

/// One decoded field value, borrowed from the datagram.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Value<'a> {
    Varint(u64),
    Fixed64(u64),
    /// A 32-bit fixed value; FRI declares none, so it is skipped as an unknown field.
    Fixed32,
    Bytes(&'a [u8]),
}

impl<'a> Value<'a> {
    /// The value as a varint, or a wire-type error naming `field`.
    pub(crate) fn varint(self, field: &'static str) -> Result<u64, FriError> {
        match self {
            Value::Varint(v) => Ok(v),
            _ => Err(FriError::WrongWireType { field }),
        }
    }

    /// The value as a proto2 `uint32` (truncated like protobuf does for out-of-range varints).
    pub(crate) fn uint32(self, field: &'static str) -> Result<u32, FriError> {
        Ok(self.varint(field)? as u32)
    }

    /// The value as a proto2 `int32` / enum (sign-extended varint).
    pub(crate) fn int32(self, field: &'static str) -> Result<i32, FriError> {
        Ok(self.varint(field)? as i64 as i32)
    }

    /// The value as a `double`.
    pub(crate) fn double(self, field: &'static str) -> Result<f64, FriError> {
        match self {
            Value::Fixed64(v) => Ok(f64::from_bits(v)),
            _ => Err(FriError::WrongWireType { field }),
        }
    }

    /// The value as length-delimited bytes (nested message or string).
    pub(crate) fn bytes(self, field: &'static str) -> Result<&'a [u8], FriError> {
        match self {
            Value::Bytes(b) => Ok(b),
            _ => Err(FriError::WrongWireType { field }),
        }
    }
}

/// Iterator over the `(field number, value)` pairs of one encoded message.
pub(crate) struct Fields<'a> {
    rest: &'a [u8],
}

impl<'a> Fields<'a> {
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        Self { rest: bytes }
    }

    /// The varints of a packed repeated field.
    pub(crate) fn packed_varints(
        bytes: &'a [u8],
    ) -> impl Iterator<Item = Result<u64, FriError>> + 'a {
        let mut reader = Self::new(bytes);
        core::iter::from_fn(move || (!reader.rest.is_empty()).then(|| reader.varint()))
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], FriError> {
        if self.rest.len() < n {
            return Err(FriError::Truncated);
        }
        let (head, tail) = self.rest.split_at(n);
        self.rest = tail;
        Ok(head)
    }

    fn varint(&mut self) -> Result<u64, FriError> {
        let mut value: u64 = 0;
        for i in 0..10 {
            let byte = *self.rest.first().ok_or(FriError::Truncated)?;
            self.rest = &self.rest[1..];
            if i == 9 && byte > 1 {
                return Err(FriError::VarintOverflow);
            }
            value |= u64::from(byte & 0x7f) << (7 * i);
            if byte & 0x80 == 0 {
                return Ok(value);
            }
        }
        Err(FriError::VarintOverflow)
    }

    fn next_field(&mut self) -> Result<(u32, Value<'a>), FriError> {
        let key = self.varint()?;
        let number = u32::try_from(key >> 3).map_err(|_| FriError::VarintOverflow)?;
        let value = match (key & 7) as u8 {
            WIRE_VARINT => Value::Varint(self.varint()?),
            WIRE_FIXED64 => {
                let b = self.take(8)?;
                let mut a = [0u8; 8];
                a.copy_from_slice(b);
                Value::Fixed64(u64::from_le_bytes(a))
            }
            WIRE_LEN => {
                let len = usize::try_from(self.varint()?).map_err(|_| FriError::Truncated)?;
                Value::Bytes(self.take(len)?)
            }
            WIRE_FIXED32 => {
                self.take(4)?;
                Value::Fixed32
            }
            other => return Err(FriError::UnsupportedWireType { wire_type: other }),
        };
        Ok((number, value))
    }
}

impl<'a> Iterator for Fields<'a> {
    type Item = Result<(u32, Value<'a>), FriError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.rest.is_empty() {
            return None;
        }
        let item = self.next_field();
        if item.is_err() {
            self.rest = &[];
        }
        Some(item)
    }
}

/// Where encoded bytes go: a real buffer, or a counter that sizes nested messages.
pub trait Sink {
    /// Appends bytes.
    fn put(&mut self, bytes: &[u8]) -> Result<(), FriError>;
}

/// Counts bytes without writing them.
#[derive(Default)]
pub(crate) struct SizeCounter(pub(crate) usize);

impl Sink for SizeCounter {
    fn put(&mut self, bytes: &[u8]) -> Result<(), FriError> {
        self.0 += bytes.len();
        Ok(())
    }
}

/// Writes into a caller-provided buffer.
pub(crate) struct SliceSink<'a> {
    buf: &'a mut [u8],
    pub(crate) len: usize,
}

impl<'a> SliceSink<'a> {
    pub(crate) fn new(buf: &'a mut [u8]) -> Self {
        Self { buf, len: 0 }
    }
}

impl Sink for SliceSink<'_> {
    fn put(&mut self, bytes: &[u8]) -> Result<(), FriError> {
        let end = self.len + bytes.len();
        let dst = self
            .buf
            .get_mut(self.len..end)
            .ok_or(FriError::BufferTooSmall)?;
        dst.copy_from_slice(bytes);
        self.len = end;
        Ok(())
    }
}

/// Decodes one protobuf message from its bytes (crate-internal: lives in a private module).
pub trait Decode: Sized {
    /// Decodes the message.
    fn decode(bytes: &[u8]) -> Result<Self, FriError>;
}

/// A protobuf message that can write its fields to a [`Sink`] (crate-internal: lives in a private module).
pub trait Encode {
    /// Writes the message's fields.
    fn encode<S: Sink>(&self, s: &mut S) -> Result<(), FriError>;

    /// The encoded length of the message's fields.
    fn encoded_len(&self) -> usize {
        let mut counter = SizeCounter::default();
        // Sizing never fails: the counter accepts everything.
        let _ = self.encode(&mut counter);
        counter.0
    }
}

fn put_varint<S: Sink>(s: &mut S, mut v: u64) -> Result<(), FriError> {
    let mut buf = [0u8; 10];
    let mut n = 0;
    loop {
        let byte = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            buf[n] = byte;
            n += 1;
            break;
        }
        buf[n] = byte | 0x80;
        n += 1;
    }
    s.put(&buf[..n])
}

fn put_key<S: Sink>(s: &mut S, field: u32, wire: u8) -> Result<(), FriError> {
    put_varint(s, (u64::from(field) << 3) | u64::from(wire))
}

/// Writes a `uint32` / `uint64` field.
pub(crate) fn put_uint<S: Sink>(s: &mut S, field: u32, v: u64) -> Result<(), FriError> {
    put_key(s, field, WIRE_VARINT)?;
    put_varint(s, v)
}

/// Writes an `int32` or enum field (negative values sign-extended to ten bytes, as protobuf does).
pub(crate) fn put_int32<S: Sink>(s: &mut S, field: u32, v: i32) -> Result<(), FriError> {
    put_uint(s, field, i64::from(v) as u64)
}

/// Writes a `double` field.
pub(crate) fn put_double<S: Sink>(s: &mut S, field: u32, v: f64) -> Result<(), FriError> {
    put_key(s, field, WIRE_FIXED64)?;
    s.put(&v.to_bits().to_le_bytes())
}

/// Writes a repeated `double` the way KUKA's SDK does: unpacked, one fixed64 field per element.
pub(crate) fn put_doubles<S: Sink>(s: &mut S, field: u32, values: &[f64]) -> Result<(), FriError> {
    values.iter().try_for_each(|&v| put_double(s, field, v))
}

/// Writes a `string` field.
pub(crate) fn put_str<S: Sink>(s: &mut S, field: u32, v: &str) -> Result<(), FriError> {
    put_key(s, field, WIRE_LEN)?;
    put_varint(s, v.len() as u64)?;
    s.put(v.as_bytes())
}

/// Writes a nested message field.
pub(crate) fn put_message<S: Sink, M: Encode>(
    s: &mut S,
    field: u32,
    m: &M,
) -> Result<(), FriError> {
    put_key(s, field, WIRE_LEN)?;
    put_varint(s, m.encoded_len() as u64)?;
    m.encode(s)
}

/// Writes an optional nested message field when present.
pub(crate) fn put_opt_message<S: Sink, M: Encode>(
    s: &mut S,
    field: u32,
    m: &Option<M>,
) -> Result<(), FriError> {
    m.as_ref().map_or(Ok(()), |m| put_message(s, field, m))
}

/// Appends doubles from a repeated field value, accepting both unpacked (fixed64) and packed encodings.
pub(crate) fn push_doubles<const N: usize>(
    dst: &mut heapless::Vec<f64, N>,
    value: Value<'_>,
    field: &'static str,
) -> Result<(), FriError> {
    let too_many = FriError::TooManyElements { field, max: N };
    match value {
        Value::Fixed64(bits) => dst.push(f64::from_bits(bits)).map_err(|_| too_many),
        Value::Bytes(packed) => {
            if packed.len() % 8 != 0 {
                return Err(FriError::Truncated);
            }
            packed.chunks_exact(8).try_for_each(|c| {
                let mut a = [0u8; 8];
                a.copy_from_slice(c);
                dst.push(f64::from_le_bytes(a)).map_err(|_| too_many)
            })
        }
        _ => Err(FriError::WrongWireType { field }),
    }
}

/// Copies a length-delimited string field into a bounded string.
pub(crate) fn bounded_str<const N: usize>(
    value: Value<'_>,
    field: &'static str,
) -> Result<heapless::String<N>, FriError> {
    let bytes = value.bytes(field)?;
    let text = core::str::from_utf8(bytes).map_err(|_| FriError::InvalidUtf8 { field })?;
    let mut s = heapless::String::new();
    s.push_str(text)
        .map_err(|_| FriError::TooManyElements { field, max: N })?;
    Ok(s)
}
