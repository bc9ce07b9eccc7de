//! The three programs, run as separate processes, speak the same protocol as the library they test.

use kerf_tests::{PROGRAMS, binary};
use std::process::Command;

#[test]
fn every_program_reports_the_same_protocol_version_and_schema_hash() {
    let expected = kerf_protocol::link::ProtocolInfo.to_string();
    for (_, program) in PROGRAMS {
        let out = Command::new(binary(program))
            .arg("protocol")
            .output()
            .unwrap();
        assert!(out.status.success(), "{program} protocol failed");
        assert_eq!(
            String::from_utf8_lossy(&out.stdout).trim(),
            expected,
            "{program}"
        );
    }
}

#[test]
fn kerf_keygen_refuses_to_overwrite_an_existing_key() {
    let dir = std::env::temp_dir().join(format!("kerf-keygen-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key = dir.join("link.key");
    let _ = std::fs::remove_file(&key);
    let first = Command::new(binary("kerf"))
        .args(["keygen", "--out"])
        .arg(&key)
        .output()
        .unwrap();
    assert!(first.status.success());
    let loaded = kerf_protocol::link::key_file::load_key_file(&key);
    assert!(loaded.is_ok(), "{:?}", loaded.err());
    let second = Command::new(binary("kerf"))
        .args(["keygen", "--out"])
        .arg(&key)
        .output()
        .unwrap();
    assert!(!second.status.success());
    assert!(String::from_utf8_lossy(&second.stderr).contains("never overwritten"));
    std::fs::remove_dir_all(&dir).unwrap();
}
