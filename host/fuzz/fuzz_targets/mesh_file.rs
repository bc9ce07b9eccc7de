//! Fuzz target: see `../drivers/mesh_file.rs`.
#![no_main]

#[path = "../drivers/mesh_file.rs"]
mod driver;

libfuzzer_sys::fuzz_target!(|data: &[u8]| driver::drive(data));
