//! A test rig around the core: a simulated clock at the FRI cycle, healthy cart I/O, an ideal
//! robot that reaches each command by the next cycle, a first-order spindle (150 ms), and a host
//! that sends a heartbeat every 100 ms. Tests break one thing at a time and watch the outputs.
#![allow(dead_code)]

use kerf_appliance::core::interface::{Inputs, Outputs, Refusal};
use kerf_appliance::core::kinematics::TcpState;
use kerf_appliance::core::limits::Limits;
use kerf_appliance::core::machine::Machine;
use kerf_appliance::core::store::Store;
use kerf_protocol::link::message::{
    ApplianceState, HostMessage, PlanHeader, PlanParameters, PlanRef, PlanVerdict,
};
use kerf_protocol::link::toolpath::{ChunkEncoder, PlanDigest, PointFlags, QuantizedPoint};

/// The reference cut's parameters at 4 mm/s.
pub fn parameters() -> PlanParameters {
    kerf_sim::plans::parameters(4.0)
}

/// One closed turn of `radius_mm` about the fixture (see [`kerf_sim::plans::circle`]).
pub fn circle(radius_mm: f64) -> Vec<QuantizedPoint> {
    kerf_sim::plans::circle(radius_mm, 0.0, None)
}

/// A quarter of the 40 mm circle, then the opposite quarter after a transfer (56 mm apart, the
/// dome between them); and the index of the transfer's point.
pub fn two_stretches() -> (Vec<QuantizedPoint>, usize) {
    let turn = circle(40.0);
    let quarter = turn.len() / 4;
    let mut points: Vec<_> = turn[..quarter].to_vec();
    let mut second = turn[2 * quarter..3 * quarter].to_vec();
    second[0].flags |= PointFlags::TRANSFER;
    points.extend(&second);
    (points, quarter)
}

/// The rig.
pub struct Rig {
    /// Boxed: the toolpath store makes the machine too large for several on a test thread's stack.
    pub machine: Machine<Box<Store>>,
    pub now_ms: u64,
    pub inputs: Inputs,
    pub out: Outputs,
    pub spindle_rpm: f64,
    /// The spindle cannot exceed this fraction of its command (a stall or a weak drive).
    pub spindle_capacity: f64,
    pub host_alive: bool,
    pub robot_alive: bool,
    pub io_alive: bool,
    /// The robot lags the command by this many radians on joint 1 (following error).
    pub robot_lag_rad: f64,
    /// Every joint command the robot received, in order.
    pub commands: Vec<[f64; 7]>,
    /// The controller's send period, ms (the rig's cycle).
    pub period_ms: u32,
    /// The controller's receive multiplier: the robot takes every this-many-th cycle's command.
    pub multiplier: u32,
    last_heartbeat_ms: u64,
}

impl Rig {
    /// A rig just powered on (the machine latched in PowerOn), every input healthy.
    pub fn new() -> Rig {
        let inputs = Inputs::healthy(0, Limits::default().ready);
        let mut rig = Rig {
            machine: Machine::new(Limits::default(), Box::new(Store::new())),
            now_ms: 0,
            inputs,
            out: Outputs {
                spindle_enable: false,
                spindle_rpm: 0,
                joints: None,
                answer: false,
                state: ApplianceState::Fault,
            },
            spindle_rpm: 0.0,
            spindle_capacity: 1.0,
            host_alive: true,
            robot_alive: true,
            io_alive: true,
            robot_lag_rad: 0.0,
            commands: Vec::new(),
            period_ms: Limits::default().cycle_ms,
            multiplier: 1,
            last_heartbeat_ms: 0,
        };
        rig.machine.host_alive(0);
        rig.cycle();
        rig
    }

    /// A rig reset to Idle.
    pub fn idle() -> Rig {
        let mut rig = Rig::new();
        rig.run_ms(20);
        rig.send(HostMessage::Reset).unwrap();
        assert_eq!(rig.state(), ApplianceState::Idle);
        rig
    }

    /// A rig with `points` loaded (and validated).
    pub fn loaded(points: &[QuantizedPoint]) -> Rig {
        let mut rig = Rig::idle();
        let verdict = rig.load(7, points, &parameters());
        assert_eq!(verdict.rejection, None, "the plan must pass");
        assert_eq!(rig.state(), ApplianceState::Loaded);
        rig
    }

    /// A rig cutting `points`.
    pub fn cutting(points: &[QuantizedPoint]) -> Rig {
        let mut rig = Rig::loaded(points);
        rig.send(HostMessage::Arm { plan_id: 7 }).unwrap();
        rig.send(HostMessage::Start { plan_id: 7 }).unwrap();
        assert!(
            rig.run_until(|r| r.state() == ApplianceState::Cutting, 10_000),
            "reaches cutting"
        );
        rig
    }

    pub fn state(&self) -> ApplianceState {
        self.machine.state()
    }

    /// Sends a host message now.
    pub fn send(&mut self, message: HostMessage) -> Result<(), Refusal> {
        self.machine.handle(&message, self.now_ms)
    }

    /// Streams a plan and commits it; the verdict.
    pub fn load(
        &mut self,
        plan_id: u32,
        points: &[QuantizedPoint],
        parameters: &PlanParameters,
    ) -> PlanVerdict {
        let digest = PlanDigest::of_plan(plan_id, parameters, points);
        self.send(HostMessage::PlanHeader(PlanHeader {
            plan_id,
            point_count: points.len() as u32,
            parameters: *parameters,
            digest,
        }))
        .unwrap();
        for chunk in ChunkEncoder::new(plan_id, points, 1024) {
            self.send(HostMessage::Chunk(chunk)).unwrap();
        }
        self.conclude(HostMessage::Commit(PlanRef { plan_id, digest }))
    }

    /// Sends a commit or a check and runs cycles until its verdict (validation runs a slice of
    /// points per cycle).
    pub fn conclude(&mut self, commit_or_check: HostMessage) -> PlanVerdict {
        if let Err(refusal) = self.send(commit_or_check) {
            panic!("refused: {refusal:?}");
        }
        for _ in 0..100_000 {
            if let Some(verdict) = self.machine.take_verdict() {
                return verdict;
            }
            self.cycle();
        }
        panic!("no verdict after 100,000 cycles");
    }

    /// One FRI cycle: a new monitoring message from the robot (unless it is silent), the
    /// controller's send period as the cycle; the robot reaches each answered command by the
    /// next message.
    pub fn cycle(&mut self) {
        let dt = f64::from(self.period_ms) / 1000.0;
        if self.host_alive && self.now_ms >= self.last_heartbeat_ms + 100 {
            self.last_heartbeat_ms = self.now_ms;
            self.machine.host_alive(self.now_ms);
        }
        if self.io_alive {
            self.inputs.io.received_ms = Some(self.now_ms);
        }
        let target = if self.out.spindle_enable {
            f64::from(self.out.spindle_rpm) * self.spindle_capacity
        } else {
            0.0
        };
        self.spindle_rpm += (target - self.spindle_rpm) * (dt / 0.15).min(1.0);
        self.inputs.io.spindle_rpm = self.spindle_rpm.round() as u32;
        if let Some(r) = self.inputs.robot.as_mut() {
            if let Some(q) = self.out.joints {
                r.measured = q;
                r.measured[0] += self.robot_lag_rad;
            }
            if self.robot_alive {
                r.received_ms = self.now_ms;
                r.sequence = r.sequence.wrapping_add(1);
                r.send_period_ms = self.period_ms;
                r.receive_multiplier = self.multiplier;
            }
        }
        let mut inputs = self.inputs;
        if !self.robot_alive {
            inputs.robot = None;
        }
        let out = self.machine.poll(self.now_ms, &inputs);
        // A command reaches the robot only in an answer.
        if out.answer || inputs.robot.is_none() {
            self.out = out;
        } else {
            self.out.spindle_enable = out.spindle_enable;
            self.out.spindle_rpm = out.spindle_rpm;
            self.out.state = out.state;
        }
        if out.answer
            && let Some(q) = out.joints
        {
            self.commands.push(q);
        }
        self.now_ms += u64::from(self.period_ms);
    }

    pub fn run_ms(&mut self, ms: u64) {
        let end = self.now_ms + ms;
        while self.now_ms < end {
            self.cycle();
        }
    }

    /// Cycles until `done` holds (true) or `max_ms` pass (false).
    pub fn run_until(&mut self, done: impl Fn(&Rig) -> bool, max_ms: u64) -> bool {
        let end = self.now_ms + max_ms;
        while self.now_ms < end {
            self.cycle();
            if done(self) {
                return true;
            }
        }
        false
    }

    /// The TCP the last command puts the cutter at.
    pub fn tcp(&self) -> TcpState {
        let limits = self.machine.limits();
        limits
            .arm()
            .tcp(self.commands.last().unwrap_or(&limits.ready))
    }
}
