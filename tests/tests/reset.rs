//! `kerf reset` against the appliance process in a cell of processes: the appliance boots
//! latched, and the operator clears the latch from the CLI alone. The command shows the fault and
//! the open interlocks, asks for confirmation, and is refused while the cause is present.

use std::process::{Command, Output};
use std::time::{Duration, Instant};

use kerf_tests::binary;
use kerf_tests::cell::Cell;
use kerf_tests::process::{run_with, said};

/// `kerf SUBCOMMAND --tcp ADDRESS --key KEY ARGS`, `input` on its standard input.
fn kerf(cell: &Cell, subcommand: &str, args: &[&str], input: &str) -> Output {
    run_with(
        Command::new(binary("kerf"))
            .arg(subcommand)
            .args(["--tcp", &cell.address, "--key"])
            .arg(cell.dir.path().join("link.key"))
            .args(args),
        input,
    )
}

/// `kerf status --json` until `done` holds for it (at most 20 s); the last one.
fn status_until(cell: &Cell, done: impl Fn(&serde_json::Value) -> bool) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let out = kerf(cell, "status", &["--json"], "");
        if out.status.success() {
            let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            if done(&s) {
                return s;
            }
            assert!(t0.elapsed() < Duration::from_secs(20), "last status {s}");
        } else {
            assert!(t0.elapsed() < Duration::from_secs(20), "{}", said(&out));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

#[test]
fn kerf_reset_clears_the_latch_after_confirmation_and_is_refused_while_the_cause_is_present() {
    let mut cell = Cell::start_for(120);
    // The CLI is the host now: the test's own session closes.
    cell.client.close();
    let booted = status_until(&cell, |s| s["state"] == "Fault");
    assert_eq!(booted["fault"], "PowerOn", "{booted}");

    // Not confirmed: nothing reset.
    let out = kerf(&cell, "reset", &[], "no\n");
    assert_eq!(out.status.code(), Some(3), "{}", said(&out));
    assert!(
        said(&out).contains("PowerOn") && said(&out).contains("not confirmed"),
        "{}",
        said(&out)
    );
    // Confirmed: once the simulators are connected (every interlock closed), the latch clears.
    let t0 = Instant::now();
    let out = loop {
        let out = kerf(&cell, "reset", &[], "reset\n");
        if out.status.success() || t0.elapsed() > Duration::from_secs(20) {
            break out;
        }
        assert!(
            said(&out).contains("cause is still present"),
            "{}",
            said(&out)
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(out.status.success(), "{}", said(&out));
    assert!(said(&out).contains("reset: Idle"), "{}", said(&out));
    let out = kerf(&cell, "reset", &["--yes"], "");
    assert!(
        out.status.success() && said(&out).contains("nothing to reset"),
        "{}",
        said(&out)
    );

    // The guard opens and stays open: the reset is refused, naming it.
    cell.cart_fault("guard");
    let latched = status_until(&cell, |s| s["state"] == "Fault");
    assert_eq!(latched["fault"], "GuardOpen", "{latched}");
    let out = kerf(&cell, "reset", &["--yes"], "");
    assert_eq!(out.status.code(), Some(3), "{}", said(&out));
    assert!(
        said(&out).contains("cause is still present") && said(&out).contains("guard"),
        "{}",
        said(&out)
    );
    let still = status_until(&cell, |_| true);
    assert_eq!(still["state"], "Fault", "{still}");
}
