//! Fuzz target: see `../drivers/link_frame.rs`.
#![no_main]

#[path = "../drivers/link_frame.rs"]
mod driver;

libfuzzer_sys::fuzz_target!(|data: &[u8]| driver::drive(data));
