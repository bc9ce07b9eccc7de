//! The event log's documented schema (`docs/event-log.md`) is the one the appliance writes: each
//! line of the page's example reads as a `LogLine` and writes back to the same bytes.

use kerf_appliance::event_log::{Entry, LogLine, Source};
use kerf_protocol::link::codes::{ErrorCode, FaultCode};
use kerf_protocol::link::message::{ApplianceState, EventKind};

/// The lines of the page's `jsonl` example.
fn documented_lines() -> Vec<String> {
    let page =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/event-log.md"))
            .unwrap_or_else(|e| panic!("docs/event-log.md: {e}"));
    let block = page
        .split("```jsonl\n")
        .nth(1)
        .and_then(|rest| rest.split("```").next())
        .unwrap_or_else(|| panic!("docs/event-log.md has no jsonl example"));
    block.lines().map(str::to_string).collect()
}

#[test]
fn the_documented_event_log_lines_read_and_write_back_byte_for_byte() {
    let lines = documented_lines();
    assert!(lines.len() >= 8, "{} example lines", lines.len());
    let read: Vec<LogLine> = lines
        .iter()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect();
    for (line, text) in read.iter().zip(&lines) {
        assert_eq!(&line.to_string(), text);
    }
    // What the lines say, as data.
    assert_eq!(read[0].event, Entry::Boot);
    assert_eq!(
        read[2].core_event(),
        Some(&EventKind::FaultRaised(FaultCode::PowerOn))
    );
    assert!(matches!(
        read[3].event,
        Entry::Refused {
            code: ErrorCode::AuthReplay,
            sequence: 7,
            ..
        }
    ));
    assert_eq!(
        read[5].core_event(),
        Some(&EventKind::StateChanged {
            from: ApplianceState::Fault,
            to: ApplianceState::Idle
        })
    );
    assert!(
        read.iter()
            .any(|l| l.source == Source::Fri && matches!(l.event, Entry::Stall { .. }))
    );
    // Every source appears in the example.
    for source in [Source::Process, Source::Core, Source::Link, Source::Fri] {
        assert!(read.iter().any(|l| l.source == source), "{source:?}");
    }
}
