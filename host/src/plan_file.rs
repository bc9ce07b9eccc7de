//! The plan file `kerf plan` writes and `kerf send` streams (`plan.json`).
//!
//! `{"format": "kerf-plan-2", "frame": "Base" | "Implant", "units": "mm", "parameters": {...},
//! "points": [[x, y, z, ax, ay, az, flags], ...]}`: positions in mm, the tool axis as a unit vector
//! from the cutter tip toward the spindle, and the point flags of
//! [`kerf_protocol::link::toolpath::PointFlags`]. A plan in the `Implant` frame (no calibration
//! given) cannot be cut: [`PlanFile::to_wire`] refuses it.

use std::path::Path;

use kerf_protocol::link::message::{CoordinateFrame, LengthUnit, PlanParameters, SafePlane};
use kerf_protocol::link::toolpath::{PointFlags, QuantizedPoint, ToolpathPoint};
use serde::{Deserialize, Serialize};

/// The format tag this build reads and writes.
pub const FORMAT: &str = "kerf-plan-2";

/// The plan's cutting parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanFileParameters {
    /// Cutter radius, mm.
    pub cutter_radius_mm: f64,
    /// Cut depth, mm.
    pub cut_depth_mm: f64,
    /// Depth passes.
    pub passes: usize,
    /// Bevel from the contour plane's normal, degrees.
    pub bevel_deg: f64,
    /// The bevel follows the scanned wall where the scan shows it.
    pub bevel_follows_wall: bool,
    /// Cutting feed, mm/s.
    pub feed_mm_s: f64,
    /// Spindle speed, rpm.
    pub spindle_rpm: u32,
    /// Point spacing, mm.
    pub spacing_mm: f64,
    /// Clearance left between the cut and the defect's edge, mm.
    #[serde(default)]
    pub clearance_mm: f64,
    /// The direction the implant goes in along (unit, pointing out of the head; the implant moves
    /// along its opposite), in the plan's frame.
    #[serde(default)]
    pub insertion_direction: Option<[f64; 3]>,
    /// The plane every move that is not cutting keeps at or above, in the plan's frame.
    pub safe_plane: SafePlaneFile,
}

/// A plan's safe plane: `normal . x = height_mm`, the implant below it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SafePlaneFile {
    /// Unit normal, away from the implant.
    pub normal: [f64; 3],
    /// Height along the normal, mm.
    pub height_mm: f64,
}

/// The plan file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlanFile {
    /// [`FORMAT`].
    pub format: String,
    /// `Base` (cuttable) or `Implant`.
    pub frame: String,
    /// `mm`.
    pub units: String,
    /// Cutting parameters.
    pub parameters: PlanFileParameters,
    /// `[x, y, z, ax, ay, az, flags]` per point.
    pub points: Vec<[f64; 7]>,
}

impl PlanFile {
    /// Reads and checks `path` (a `plan.json`, or the directory holding one).
    pub fn read(path: &Path) -> Result<PlanFile, String> {
        let file = if path.is_dir() {
            path.join("plan.json")
        } else {
            path.to_path_buf()
        };
        let at = |e: String| format!("plan file {}: {e}", file.display());
        let text = std::fs::read_to_string(&file).map_err(|e| at(e.to_string()))?;
        let plan: PlanFile = serde_json::from_str(&text).map_err(|e| at(e.to_string()))?;
        if plan.format != FORMAT {
            return Err(at(format!(
                "format {:?}, this kerf reads {FORMAT:?}; re-run `kerf plan`",
                plan.format
            )));
        }
        if plan.units != "mm" {
            return Err(at(format!("units {:?}; plans are in mm", plan.units)));
        }
        if plan.points.is_empty() {
            return Err(at("no points".into()));
        }
        Ok(plan)
    }

    /// The plan as the link carries it: parameters and quantized points, refused when it is not
    /// in the robot base frame or a point cannot be carried (non-finite, out of range, bad flags).
    pub fn to_wire(&self) -> Result<(PlanParameters, Vec<QuantizedPoint>), String> {
        if self.frame != "Base" {
            return Err(format!(
                "the plan is in the {} frame, not the robot base: plan again with `--calibration` (the implant's fiducial touches)",
                self.frame
            ));
        }
        let p = &self.parameters;
        let parameters = PlanParameters {
            frame: CoordinateFrame::Base,
            unit: LengthUnit::Millimetre,
            cutter_radius_mm: p.cutter_radius_mm as f32,
            cut_depth_mm: p.cut_depth_mm as f32,
            passes: u8::try_from(p.passes).map_err(|_| format!("{} passes", p.passes))?,
            bevel_deg: p.bevel_deg as f32,
            feed_mm_s: p.feed_mm_s as f32,
            spindle_rpm: p.spindle_rpm,
            safe_plane: SafePlane {
                normal: p.safe_plane.normal.map(|v| v as f32),
                height_mm: p.safe_plane.height_mm as f32,
            },
        };
        let points = self
            .points
            .iter()
            .enumerate()
            .map(|(i, q)| {
                let flags = u8::try_from(q[6] as i64)
                    .ok()
                    .filter(|f| f64::from(*f) == q[6])
                    .ok_or_else(|| format!("point {i}: flags {} are not a flag byte", q[6]))?;
                ToolpathPoint {
                    position_mm: [q[0], q[1], q[2]],
                    axis: [q[3], q[4], q[5]],
                    flags: PointFlags(flags),
                }
                .quantize()
                .map_err(|e| format!("point {i}: {e:?}"))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok((parameters, points))
    }
}
