//! A plan streamed into the appliance's core in this process, as the link's session would.

use std::borrow::BorrowMut;

use kerf_appliance::core::machine::Machine;
use kerf_appliance::core::store::Store;
use kerf_protocol::link::message::{HostMessage, PlanHeader, PlanParameters, PlanRef};
use kerf_protocol::link::toolpath::{ChunkEncoder, PlanDigest, QuantizedPoint};

/// Sends plan `plan_id` (`points` with `parameters`) to the core `machine` at `now_ms`: its
/// header, its chunks and its commit, each of which the core must take. The core then validates
/// it a slice of points per cycle.
pub fn stream_plan<S: BorrowMut<Store>>(
    machine: &mut Machine<S>,
    plan_id: u32,
    parameters: &PlanParameters,
    points: &[QuantizedPoint],
    now_ms: u64,
) {
    let digest = PlanDigest::of_plan(plan_id, parameters, points);
    let header = HostMessage::PlanHeader(PlanHeader {
        plan_id,
        point_count: points.len() as u32,
        parameters: *parameters,
        digest,
    });
    let chunks = ChunkEncoder::new(plan_id, points, 1024).map(HostMessage::Chunk);
    let commit = HostMessage::Commit(PlanRef { plan_id, digest });
    for message in std::iter::once(header).chain(chunks).chain([commit]) {
        if let Err(refusal) = machine.handle(&message, now_ms) {
            panic!("the core refused part of plan {plan_id}: {refusal:?}");
        }
    }
}
