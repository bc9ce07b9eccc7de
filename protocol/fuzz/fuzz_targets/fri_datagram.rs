//! Fuzz target: see `../drivers/fri_datagram.rs`.
#![no_main]

#[path = "../drivers/fri_datagram.rs"]
mod driver;

libfuzzer_sys::fuzz_target!(|data: &[u8]| driver::drive(data));
