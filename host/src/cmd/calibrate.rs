//! `kerf calibrate tcp` and `kerf localize`: the tool tip from pivot poses, the implant from
//! fiducial touches.

use std::path::PathBuf;

use kerf_host::calibration::fiducials::{FiducialTouch, localize};
use kerf_host::calibration::pivot::{PivotParams, calibrate};
use kerf_host::frames::{Base, Flange, Rigid};
use nalgebra::Matrix4;
use serde::Deserialize;

use super::Failure;

/// Arguments of `kerf calibrate tcp`.
#[derive(clap::Args)]
pub struct TcpArgs {
    /// Pivot poses: JSON `{"poses": [4x4 flange -> base matrices, row-major, mm]}` (ten or more).
    #[arg(long)]
    poses: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

/// Arguments of `kerf localize`.
#[derive(clap::Args)]
pub struct LocalizeArgs {
    /// Fiducial touches: JSON `{"fiducials": [{"name", "implant": [x, y, z], "base": [x, y, z]}]}`.
    #[arg(long)]
    touches: PathBuf,
    /// Largest accepted fiducial registration error, mm.
    #[arg(long, default_value_t = 0.5)]
    max_fre: f64,
    /// Where to write the implant -> base transform (JSON).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

#[derive(Deserialize)]
struct PoseFile {
    poses: Vec<[[f64; 4]; 4]>,
}

#[derive(Deserialize)]
struct TouchFile {
    fiducials: Vec<FiducialTouch>,
}

fn read<T: for<'de> Deserialize<'de>>(path: &PathBuf, what: &str) -> Result<T, Failure> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Failure::Input(format!("{}: {e}", path.display())))?;
    serde_json::from_str(&text)
        .map_err(|e| Failure::Input(format!("{}: not a {what} file ({e})", path.display())))
}

/// Runs `kerf calibrate tcp`.
pub fn run_tcp(args: TcpArgs) -> Result<(), Failure> {
    let file: PoseFile = read(&args.poses, "pivot pose")?;
    let poses = file
        .poses
        .iter()
        .enumerate()
        .map(|(i, m)| {
            Rigid::<Flange, Base>::from_matrix(&Matrix4::from_fn(|r, c| m[r][c])).ok_or_else(|| {
                Failure::Input(format!(
                    "{}: pose {i} is not a rigid transform",
                    args.poses.display()
                ))
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let c =
        calibrate(&poses, &PivotParams::default()).map_err(|e| Failure::Refused(e.to_string()))?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&c).map_err(|e| Failure::Input(e.to_string()))?
        );
    } else {
        let [x, y, z] = c.tip_in_flange;
        println!("tool tip in the flange frame: [{x:.4}, {y:.4}, {z:.4}] mm");
        println!(
            "pivot residual rms {:.4} mm, max {:.4} mm over {} poses; rotation spread {:.1} deg",
            c.rms_mm, c.max_mm, c.poses, c.rotation_spread_deg
        );
    }
    Ok(())
}

/// Runs `kerf localize`.
pub fn run_localize(args: LocalizeArgs) -> Result<(), Failure> {
    let file: TouchFile = read(&args.touches, "fiducial touch")?;
    let fit =
        localize(&file.fiducials, args.max_fre).map_err(|e| Failure::Refused(e.to_string()))?;
    let record = fit.transform.record();
    if let Some(out) = &args.out {
        let text =
            serde_json::to_string_pretty(&record).map_err(|e| Failure::Input(e.to_string()))?;
        std::fs::write(out, text + "\n")
            .map_err(|e| Failure::Input(format!("{}: {e}", out.display())))?;
    }
    if args.json {
        let value = serde_json::json!({ "transform": record, "fre_rms_mm": fit.fre_rms_mm, "fre_max_mm": fit.fre_max_mm });
        println!("{value}");
    } else {
        println!("implant -> base transform:");
        for row in &record.matrix {
            println!(
                "  {:>12.6} {:>12.6} {:>12.6} {:>12.4}",
                row[0], row[1], row[2], row[3]
            );
        }
        println!(
            "fiducial registration error: rms {:.4} mm, max {:.4} mm",
            fit.fre_rms_mm, fit.fre_max_mm
        );
    }
    Ok(())
}
