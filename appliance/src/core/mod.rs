//! The safety core: everything that decides what the cart may do.
//!
//! - [`limits`]: the configured limits (envelope, tool, spindle, robot, timeouts);
//! - [`kinematics`]: the LBR iiwa 7 R800's forward kinematics, Jacobian and a damped
//!   least-squares inverse for position and tool axis, and its closed-form postures;
//! - [`ready_posture`]: the posture the arm works around, searched for the tool and the fixture;
//! - [`store`]: the bounded toolpath store filled from chunks, with its digest;
//! - [`validate`]: whole-plan validation before anything moves;
//! - [`interlocks`]: the normally-closed inputs and what losing each one does;
//! - [`spindle`]: spindle supervision (at speed, stall, spindown);
//! - [`motion`]: interpolation along the path at the planned feed;
//! - [`rehearsal`]: a plan's motion followed cycle by cycle before it is cut;
//! - [`robot_pace`]: the controller's pace (new, duplicate and answered messages, the step);
//! - [`interface`]: what the core reads and commands each cycle, and a refusal's reason;
//! - [`events`]: the bounded queue of numbered events for the event log;
//! - [`plan_lifecycle`]: a plan received, digest-checked, validated, loaded or dropped;
//! - [`mode`]: the state as a type carrying each state's data (the plan, the step, the motion);
//! - [`machine`]: the state machine tying them together;
//! - [`session`]: the kerf link in front of it (handshake, authentication, replay, nacks).

pub mod events;
pub mod interface;
pub mod interlocks;
pub mod kinematics;
pub mod limits;
pub mod machine;
pub mod mode;
pub mod motion;
pub mod plan_lifecycle;
pub mod ready_posture;
pub mod rehearsal;
pub mod robot_pace;
pub mod session;
pub mod spindle;
pub mod store;
pub mod validate;
