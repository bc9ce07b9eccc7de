//! A commit whose `Verdict` message the line lost whole: the host's link client reads the
//! outcome from the status when the status can tell it (the plan loaded under its own id and
//! point count: accepted) and reports no verdict otherwise (a rejection's reason is not in the
//! status), never an acceptance it cannot show.

use std::os::unix::net::UnixStream;

use kerf_host::link_client::LinkError;
use kerf_protocol::link::LinkKey;
use kerf_protocol::link::message::{ApplianceMessage, ApplianceState, HostMessage};
use kerf_tests::cell::KEY_HEX;
use kerf_tests::noisy_link::{Appliance, client_on};

#[test]
fn a_commit_whose_verdict_is_lost_is_confirmed_by_the_status_and_a_lost_rejection_stays_unknown() {
    let key = LinkKey::from_hex(KEY_HEX).unwrap();
    let appliance = Appliance::new(key.clone());
    let (host_end, appliance_end) = UnixStream::pair().unwrap();
    appliance.serve_losing(appliance_end, |m| matches!(m, ApplianceMessage::Verdict(_)));
    let mut client = client_on(&host_end, key).unwrap();
    client.request("the reset", &HostMessage::Reset).unwrap();
    let parameters = kerf_sim::plans::parameters(4.0);

    let points = kerf_sim::plans::circle(5.0, 0.0, None);
    let verdict = client
        .send_plan(1, &parameters, &points, false, &mut |_, _| {})
        .unwrap_or_else(|e| panic!("the status shows plan 1 loaded: {e}"));
    assert_eq!((verdict.plan.plan_id, verdict.rejection), (1, None));
    {
        let guard = appliance.lock();
        assert_eq!(guard.0.state(), ApplianceState::Loaded);
        assert_eq!(guard.0.stored_points(), &points[..]);
    }

    // A plan far outside the work envelope: rejected, and the lost verdict stays unknown.
    let far = kerf_sim::plans::circle(400.0, 0.0, Some(200));
    match client.send_plan(2, &parameters, &far, false, &mut |_, _| {}) {
        Err(LinkError::NoVerdict) => {}
        other => panic!("a rejection whose verdict was lost must not pass: {other:?}"),
    }
    assert_eq!(appliance.lock().0.state(), ApplianceState::Idle);
    drop(host_end);
}
