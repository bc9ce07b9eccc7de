//! Regression tests, each named after the defect it keeps out. The core runs on a simulated clock
//! against the rig in `support/`.

mod support;

use kerf_protocol::link::message::{ApplianceState as S, EventKind, HostMessage};
use support::{Rig, circle, two_stretches};

#[test]
fn a_hold_that_reaches_the_end_of_a_stretch_stays_a_hold_instead_of_starting_the_transfer() {
    let (points, _) = two_stretches();
    // The cycles a cut takes to the transfer's start: the stretch decelerates to rest on its
    // last point over its last cycles, and a hold in them comes to rest there too.
    let mut reference = Rig::cutting(&points);
    let mut to_transfer = 0;
    while reference.state() == S::Cutting {
        reference.cycle();
        to_transfer += 1;
    }
    assert_eq!(
        reference.state(),
        S::Approach,
        "the transfer follows the stretch"
    );
    for before_end in 1..=40 {
        let mut rig = Rig::cutting(&points);
        for _ in 0..to_transfer - before_end {
            rig.cycle();
        }
        assert_eq!(rig.state(), S::Cutting);
        rig.send(HostMessage::Hold).unwrap();
        let mut states = vec![rig.state()];
        while rig.state() != S::Held {
            rig.cycle();
            states.push(rig.state());
            assert!(rig.now_ms < 600_000, "reaches Held");
        }
        assert!(
            states.iter().all(|s| matches!(s, S::Holding | S::Held)),
            "held {before_end} cycles before the stretch's end: went {states:?}"
        );
        rig.send(HostMessage::Resume).unwrap();
        assert!(
            rig.run_until(|r| r.state() == S::Done, 120_000),
            "the resumed cut finishes"
        );
        let kinds: Vec<_> = std::iter::from_fn(|| rig.machine.pop_event())
            .map(|e| e.kind)
            .collect();
        assert!(kinds.contains(&EventKind::CutComplete { plan_id: 7 }));
    }
}

#[test]
fn a_hold_is_in_effect_when_it_is_acknowledged() {
    let mut rig = Rig::cutting(&circle(5.0));
    rig.run_ms(500);
    rig.send(HostMessage::Hold).unwrap();
    assert_eq!(
        rig.machine.status(&rig.inputs).state,
        S::Holding,
        "the status sent with the ack shows the hold"
    );
}

#[test]
fn an_abort_during_the_last_retract_drops_the_plan() {
    let mut rig = Rig::cutting(&circle(5.0));
    assert!(rig.run_until(|r| r.state() == S::Retract, 120_000));
    rig.send(HostMessage::Abort).unwrap();
    assert!(rig.run_until(|r| r.state() == S::Idle, 10_000));
    assert!(rig.machine.loaded().is_none(), "nothing stays loaded");
    assert!(rig.machine.stored_points().is_empty());
    assert!(!rig.out.spindle_enable);
}
