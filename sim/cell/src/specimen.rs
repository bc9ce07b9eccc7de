//! A specimen's files, as `kerf-sim specimen` writes them into one folder (the study keeps the
//! models of a real case apart from each scan's files), and the command lines that plan it with
//! `kerf plan`, cut it with `kerf-sim cut` and seat it with `kerf-sim seat`.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Where a specimen's files are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Specimen {
    /// The CT skull model (`ct.ply`).
    pub ct: PathBuf,
    /// The implant model (`implant.ply`, CT frame).
    pub implant: PathBuf,
    /// The skull with its defect (`defective.ply`, CT frame: what the implant is seated in).
    pub defective: PathBuf,
    /// The handheld scan of the defect (`scan.ply`, scan frame).
    pub scan: PathBuf,
    /// The picked landmark pairs (`landmarks.json`).
    pub landmarks: PathBuf,
    /// The fiducial touches that localize the implant in the robot frame (`touches.json`).
    pub touches: PathBuf,
    /// The implant's true pose on its fixture (`implant_pose.json`, for the cut simulator).
    pub implant_pose: PathBuf,
    /// The ground truth (`truth.json`: the true scan pose and defect edges).
    pub truth: PathBuf,
}

impl Specimen {
    /// A specimen whose files are all in `dir` (`kerf-sim specimen --out dir`).
    pub fn in_folder(dir: &Path) -> Specimen {
        Specimen::split(dir, dir)
    }

    /// A specimen whose models (`ct.ply`, `implant.ply`, `defective.ply`) are in `models` and whose scan, picks
    /// and truths are in `scan` (one folder per scan of a case).
    pub fn split(models: &Path, scan: &Path) -> Specimen {
        Specimen {
            ct: models.join("ct.ply"),
            implant: models.join("implant.ply"),
            defective: models.join("defective.ply"),
            scan: scan.join("scan.ply"),
            landmarks: scan.join("landmarks.json"),
            touches: scan.join("touches.json"),
            implant_pose: scan.join("implant_pose.json"),
            truth: scan.join("truth.json"),
        }
    }

    /// `kerf plan` on the specimen into `out`, calibrated from its fiducial touches when
    /// `calibrated` (the plan is then in the robot's frame): further options go after it.
    pub fn plan(&self, kerf: &Path, out: &Path, calibrated: bool) -> Command {
        let mut command = Command::new(kerf);
        command
            .arg("plan")
            .arg("--ct")
            .arg(&self.ct)
            .arg("--scan")
            .arg(&self.scan)
            .arg("--implant")
            .arg(&self.implant)
            .arg("--landmarks")
            .arg(&self.landmarks)
            .arg("--out")
            .arg(out);
        if calibrated {
            command.arg("--calibration").arg(&self.touches);
        }
        command
    }

    /// `kerf-sim command` on the specimen's implant at its true pose, swept along the robot's
    /// logged `trajectory` with the cell's 1 mm cutter radius, writing into `out`.
    fn swept(&self, sim: &Path, command: &str, trajectory: &Path, out: &Path) -> Command {
        let mut c = Command::new(sim);
        c.arg(command)
            .arg("--implant")
            .arg(&self.implant)
            .arg("--trajectory")
            .arg(trajectory)
            .args(["--cutter-radius", "1.0"])
            .arg("--implant-pose")
            .arg(&self.implant_pose)
            .arg("--out")
            .arg(out);
        c
    }

    /// `kerf-sim cut` of the specimen's implant at its true pose along the robot's logged
    /// `trajectory` (a 1 mm cutter radius, the cell's) into `out`: further options go after it.
    pub fn cut(&self, sim: &Path, trajectory: &Path, out: &Path) -> Command {
        self.swept(sim, "cut", trajectory, out)
    }

    /// `kerf-sim seat` of the specimen's implant, cut along the robot's logged `trajectory` (a
    /// 1 mm cutter radius), pressed into its defective skull along `direction` into `out`.
    pub fn seat(&self, sim: &Path, trajectory: &Path, direction: [f64; 3], out: &Path) -> Command {
        let [x, y, z] = direction;
        let mut command = self.swept(sim, "seat", trajectory, out);
        command
            .arg("--skull")
            .arg(&self.defective)
            // One argument: a direction whose first component is negative is no flag.
            .arg(format!("--direction={x:.9},{y:.9},{z:.9}"))
            .arg("--truth")
            .arg(&self.truth);
        command
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_split_specimen_takes_its_models_from_one_folder_and_its_scan_from_the_other() {
        let s = Specimen::split(Path::new("case"), Path::new("case/seed1"));
        assert_eq!(s.ct, Path::new("case/ct.ply"));
        assert_eq!(s.implant, Path::new("case/implant.ply"));
        assert_eq!(s.scan, Path::new("case/seed1/scan.ply"));
        assert_eq!(s.touches, Path::new("case/seed1/touches.json"));
        let plan = s.plan(Path::new("kerf"), Path::new("out"), true);
        let args: Vec<_> = plan.get_args().map(|a| a.to_string_lossy()).collect();
        assert_eq!(
            args,
            [
                "plan",
                "--ct",
                "case/ct.ply",
                "--scan",
                "case/seed1/scan.ply",
                "--implant",
                "case/implant.ply",
                "--landmarks",
                "case/seed1/landmarks.json",
                "--out",
                "out",
                "--calibration",
                "case/seed1/touches.json"
            ]
        );
        let uncalibrated =
            Specimen::in_folder(Path::new("c")).plan(Path::new("kerf"), Path::new("o"), false);
        assert!(!uncalibrated.get_args().any(|a| a == "--calibration"));
    }

    #[test]
    fn a_seat_direction_whose_first_component_is_negative_is_passed_as_a_value_not_a_flag() {
        let seat = Specimen::in_folder(Path::new("c")).seat(
            Path::new("kerf-sim"),
            Path::new("robot.csv"),
            [-0.07, 0.02, 0.997],
            Path::new("seat"),
        );
        let args: Vec<_> = seat.get_args().map(|a| a.to_string_lossy()).collect();
        assert!(
            args.contains(&"--direction=-0.070000000,0.020000000,0.997000000".into()),
            "{args:?}"
        );
    }
}
