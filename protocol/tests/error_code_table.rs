//! The published error and fault tables (`protocol/ERROR_CODES.md`) are exactly the codes on the wire.

use kerf_protocol::link::{ErrorCode, FaultCode};

fn render() -> String {
    let mut out = String::from(
        "# Kerf link: error and fault codes\n\n\
         Generated from `protocol/src/link/codes.rs` and checked by `protocol/tests/error_code_table.rs`\n\
         (run `KERF_BLESS=1 cargo test -p kerf-protocol --test error_code_table` after changing a code).\n\
         Numbers are the wire values; they are never reused.\n\n\
         ## Error codes (nack and plan verdicts)\n\n\
         Ranges: 1-19 framing and handshake, 20-29 authentication, 30-49 plan transfer,\n\
         50-79 plan validation (the detail is the offending point index), 80-99 state.\n\n\
         | code | name | meaning |\n|---:|---|---|\n",
    );
    for c in ErrorCode::ALL {
        out += &format!(
            "| {} | `{}` | {} |\n",
            c.number(),
            c.name(),
            c.description()
        );
    }
    out += "\n## Fault codes (latched alarms)\n\n| code | name | meaning |\n|---:|---|---|\n";
    for c in FaultCode::ALL {
        out += &format!(
            "| {} | `{}` | {} |\n",
            c.number(),
            c.name(),
            c.description()
        );
    }
    out
}

#[test]
fn published_table_matches_the_codes() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("ERROR_CODES.md");
    if std::env::var_os("KERF_BLESS").is_some() {
        std::fs::write(&path, render()).unwrap();
    }
    let published = std::fs::read_to_string(&path).expect("protocol/ERROR_CODES.md");
    assert_eq!(published, render(), "ERROR_CODES.md is out of date");
}

#[test]
fn codes_are_unique_and_round_trip_through_their_numbers() {
    let mut seen = std::collections::HashSet::new();
    for c in ErrorCode::ALL {
        assert!(seen.insert(c.number()), "duplicate error {}", c.number());
        assert_eq!(ErrorCode::from_number(c.number()), Some(*c));
    }
    let mut seen = std::collections::HashSet::new();
    for c in FaultCode::ALL {
        assert!(seen.insert(c.number()), "duplicate fault {}", c.number());
        assert_eq!(FaultCode::from_number(c.number()), Some(*c));
    }
    assert_eq!(ErrorCode::from_number(0), None);
    assert_eq!(FaultCode::from_number(999), None);
}

#[test]
fn an_unknown_code_number_does_not_decode() {
    // Nack { seq: 1, code: 999, detail: 0 } in postcard: variant 2, seq 1, u16 varint 999 = e7 07, 0.
    let body = [0x02, 0x01, 0xe7, 0x07, 0x00];
    assert!(postcard::from_bytes::<kerf_protocol::link::ApplianceMessage>(&body).is_err());
    let known = [0x02, 0x01, 0x03, 0x00];
    assert_eq!(
        postcard::from_bytes::<kerf_protocol::link::ApplianceMessage>(&known).unwrap(),
        kerf_protocol::link::ApplianceMessage::Nack {
            seq: 1,
            code: ErrorCode::FrameCrc,
            detail: 0
        }
    );
}
