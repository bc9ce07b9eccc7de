//! The simulated Kerf cell around the two programs, as `kerf demo`, the real-anatomy study and the
//! cross-process tests set it up: the cell's processes and ports on loopback with a
//! pseudo-terminal for the serial link ([`loopback`]), and a specimen's files with the commands
//! that plan and cut it ([`specimen`]). It holds no planning or safety logic: only where things
//! are and how the programs are started.

pub mod loopback;
pub mod specimen;
