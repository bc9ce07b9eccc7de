//! The toolpath store: a plan's header and its points, filled chunk by chunk in order, of bounded
//! capacity ([`CAPACITY`] points, 20 bytes each, about 330 kB), checked against its digest before
//! it is handed to validation.

use heapless::Vec;
use kerf_protocol::link::codes::ErrorCode;
use kerf_protocol::link::message::{PlanHeader, PlanParameters, PlanRef, ToolpathChunk};
use kerf_protocol::link::toolpath::{ChunkDecoder, PlanDigest, QuantizedPoint};

/// Points the store holds.
pub const CAPACITY: usize = 16_384;

/// A refusal with the point or chunk it concerns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StoreError {
    /// The reason.
    pub code: ErrorCode,
    /// For an out-of-order chunk the index expected next; for a malformed one its first index.
    pub index: Option<u32>,
}

impl StoreError {
    fn new(code: ErrorCode) -> Self {
        Self { code, index: None }
    }
}

/// The plan being received or held.
#[derive(Debug, Clone)]
pub struct Store {
    header: Option<PlanHeader>,
    points: Vec<QuantizedPoint, CAPACITY>,
}

impl Default for Store {
    fn default() -> Self {
        Self::new()
    }
}

impl Store {
    /// An empty store.
    pub const fn new() -> Self {
        Self {
            header: None,
            points: Vec::new(),
        }
    }

    /// Forgets any plan.
    pub fn clear(&mut self) {
        self.header = None;
        self.points.clear();
    }

    /// Starts a plan; any previous one is dropped.
    pub fn begin(&mut self, header: &PlanHeader) -> Result<(), StoreError> {
        self.clear();
        if header.point_count == 0 {
            return Err(StoreError::new(ErrorCode::EmptyPlan));
        }
        if header.point_count as usize > CAPACITY {
            return Err(StoreError::new(ErrorCode::PlanTooLarge));
        }
        self.header = Some(header.clone());
        Ok(())
    }

    /// Appends a chunk, which must start at the next expected point. A chunk that does not decode
    /// leaves the store as it was.
    pub fn append(&mut self, chunk: &ToolpathChunk) -> Result<(), StoreError> {
        let header = self
            .header
            .as_ref()
            .ok_or(StoreError::new(ErrorCode::NoPlanHeader))?;
        if chunk.plan_id != header.plan_id {
            return Err(StoreError::new(ErrorCode::PlanIdMismatch));
        }
        let expected = self.points.len() as u32;
        if chunk.first_index != expected {
            return Err(StoreError {
                code: ErrorCode::ChunkOutOfOrder,
                index: Some(expected),
            });
        }
        if expected + u32::from(chunk.point_count) > header.point_count {
            return Err(StoreError {
                code: ErrorCode::ChunkMalformed,
                index: Some(chunk.first_index),
            });
        }
        let before = self.points.len();
        for point in ChunkDecoder::new(chunk) {
            let pushed = point.ok().map(|p| self.points.push(p).is_ok());
            if pushed != Some(true) {
                self.points.truncate(before);
                return Err(StoreError {
                    code: ErrorCode::ChunkMalformed,
                    index: Some(chunk.first_index),
                });
            }
        }
        Ok(())
    }

    /// Checks that the whole plan named by `plan` is here and matches its digest.
    pub fn finish(&self, plan: &PlanRef) -> Result<(), StoreError> {
        let header = self
            .header
            .as_ref()
            .ok_or(StoreError::new(ErrorCode::NoPlanHeader))?;
        if plan.plan_id != header.plan_id {
            return Err(StoreError::new(ErrorCode::PlanIdMismatch));
        }
        if self.points.len() as u32 != header.point_count {
            return Err(StoreError {
                code: ErrorCode::PlanIncomplete,
                index: Some(self.points.len() as u32),
            });
        }
        let digest = PlanDigest::of_plan(header.plan_id, &header.parameters, &self.points);
        if digest != header.digest || digest != plan.digest {
            return Err(StoreError::new(ErrorCode::DigestMismatch));
        }
        Ok(())
    }

    /// The plan's header, once begun.
    pub fn header(&self) -> Option<&PlanHeader> {
        self.header.as_ref()
    }

    /// The plan's parameters, once begun.
    pub fn parameters(&self) -> Option<&PlanParameters> {
        self.header.as_ref().map(|h| &h.parameters)
    }

    /// The points received so far.
    pub fn points(&self) -> &[QuantizedPoint] {
        &self.points
    }
}
