//! What `kerf demo` reads back from the files its steps wrote: the specimen's truth, the plan's
//! report, and the cut, gap and seat simulators' results. Only the figures the demo shows are
//! read, each one required: a file without one is an error that names the file, never a default.

use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use super::Failure;

/// Reads `path` as a `T`; `what` names it in the error.
pub fn read<T: DeserializeOwned>(path: &Path, what: &str) -> Result<T, Failure> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Failure::Input(format!("{what} ({}): {e}", path.display())))?;
    parse(&text, what)
}

/// Parses `text` as a `T`; `what` names it in the error.
pub fn parse<T: DeserializeOwned>(text: &str, what: &str) -> Result<T, Failure> {
    serde_json::from_str(text).map_err(|e| Failure::Input(format!("{what}: {e}")))
}

/// `truth.json`: the specimen's bone thickness (the cut goes through it).
#[derive(Debug, Deserialize)]
pub struct Truth {
    /// Thickness of the phantom's bone, and of its implant, mm.
    pub bone_thickness_mm: f64,
}

/// The plan's `report.json`, as far as the demo shows it.
#[derive(Debug, Deserialize)]
pub struct PlanReport {
    /// The predicted gap at the top face (`null`: that face is not cut through).
    pub gap_top: Option<Predicted>,
    /// The predicted gap at the bottom face.
    pub gap_bottom: Option<Predicted>,
    /// The error budget and the clearance chosen from it.
    pub budget: Budget,
    /// The insertion direction.
    pub insertion: Insertion,
}

/// A predicted gap, mm.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Predicted {
    /// Mean over the stations.
    pub mean_mm: f64,
    /// Worst station.
    pub max_mm: f64,
}

/// The clearance the plan left.
#[derive(Debug, Deserialize)]
pub struct Budget {
    /// Clearance between the cut and the defect's edge, mm.
    pub clearance_mm: f64,
}

/// The direction the implant goes in along.
#[derive(Debug, Deserialize)]
pub struct Insertion {
    /// Unit vector out of the head, implant frame.
    pub direction: [f64; 3],
}

/// `cut/cut.json`: whether any cutter position reached into the kept implant away from the plan.
#[derive(Debug, Deserialize)]
pub struct Cut {
    /// The check against the planned path (the demo passes the plan, so it is always made).
    pub stray: StrayCuts,
}

/// The cut simulator's stray-cut check.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct StrayCuts {
    /// Cutter positions checked.
    pub checked: u64,
    /// Of them, inside the kept implant away from the planned kerf.
    pub stray: u64,
}

/// `kerf-sim gap --json`: the measured gap at each face (`None` where the cut does not close
/// around the part there).
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Measured {
    /// At the top face.
    pub top: Option<MeasuredGap>,
    /// At the bottom face.
    pub bottom: Option<MeasuredGap>,
}

/// One face's measured gap against the true defect edge.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct MeasuredGap {
    /// Mean, mm.
    pub mean_mm: f64,
    /// Worst, mm.
    pub max_mm: f64,
    /// RMS, mm.
    pub rms_mm: f64,
    /// Share of the edge under 1 mm.
    pub under_1mm: f64,
    /// Share of the edge where the implant is too large.
    pub too_large: f64,
    /// The deepest interference (negative: too large), mm.
    pub worst_interference_mm: f64,
}

/// `seat/seat.json`, as far as the demo shows it.
#[derive(Debug, Deserialize)]
pub struct SeatFile {
    /// The pressing.
    pub seat: Pressing,
}

/// What pressing the implant in found.
#[derive(Debug, Deserialize)]
pub struct Pressing {
    /// The outcome.
    pub result: Seat,
}

/// Whether the cut implant seats.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Seat {
    /// It went all the way in.
    pub seats: bool,
    /// Where it stopped above its seat when it does not, mm.
    pub jam_height_mm: f64,
    /// The deepest the implant is in bone at its seat, mm.
    pub deepest_interference_mm: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_figure_is_an_error_naming_the_file_not_a_default() {
        let e = parse::<Truth>(r#"{"scan_pose": []}"#, "truth.json").unwrap_err();
        assert!(
            matches!(&e, Failure::Input(m) if m.starts_with("truth.json: missing field `bone_thickness_mm`")),
            "{e:?}"
        );
        let cut: Result<Cut, _> = parse(r#"{"stray": null}"#, "cut/cut.json");
        assert!(cut.is_err(), "a cut checked against no plan is refused");
        let t: Truth = parse(r#"{"bone_thickness_mm": 6.5, "other": 1}"#, "truth.json").unwrap();
        assert_eq!(t.bone_thickness_mm, 6.5);
    }
}
