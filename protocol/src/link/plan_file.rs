//! The plan file `kerf plan` writes and `kerf send` streams (`plan.json`), std only: the host
//! writes and sends it, the appliance's `check-plan` and the simulators' study validate it.
//!
//! `{"format": "kerf-plan-3", "frame": "Base" | "Implant", "units": "Millimetre", "parameters":
//! {...}, "points": [{"position_mm": [x, y, z], "axis": [ax, ay, az], "flags": ["CUTTING", ...]},
//! ...]}`: the protocol's own types ([`CoordinateFrame`], [`LengthUnit`], [`ToolpathPoint`] with
//! its [`PointFlags`](super::toolpath::PointFlags) by name), positions in mm, the tool axis a
//! unit vector from the cutter tip toward the spindle. A plan in the `Implant` frame (no
//! calibration given) cannot be cut: [`PlanFile::to_wire`] refuses it.

use std::path::Path;

use super::message::{
    CoordinateFrame, LengthUnit, PlanParameters, REFERENCE_TOOL_TIP_MM, SafePlane, ToolSpec,
};
use super::toolpath::{QuantizedPoint, ToolpathPoint};
use serde::{Deserialize, Serialize};

/// The format tag this build reads and writes.
pub const FORMAT: &str = "kerf-plan-3";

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
    /// The tool the plan was made for.
    pub tool: ToolFile,
}

/// The tool a plan was made for: its identifier and its tip in the flange frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ToolFile {
    /// The tool's identifier (the appliance's `tool_id`).
    pub id: u32,
    /// The cutter tip in the flange frame, mm (the pivot calibration's).
    pub tip_mm: [f64; 3],
}

impl ToolFile {
    /// The reference cell's tool (the appliance's default limits): identifier 1, its tip at
    /// [`REFERENCE_TOOL_TIP_MM`].
    pub const REFERENCE: ToolFile = ToolFile {
        id: 1,
        tip_mm: REFERENCE_TOOL_TIP_MM,
    };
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
    /// The points' frame: `Base` (cuttable) or `Implant`.
    pub frame: CoordinateFrame,
    /// The points' length unit (millimetres).
    pub units: LengthUnit,
    /// Cutting parameters.
    pub parameters: PlanFileParameters,
    /// The toolpath.
    pub points: Vec<ToolpathPoint>,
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
        if plan.units != LengthUnit::Millimetre {
            return Err(at(format!(
                "units {:?}; plans are in millimetres",
                plan.units
            )));
        }
        if !matches!(plan.frame, CoordinateFrame::Base | CoordinateFrame::Implant) {
            return Err(at(format!(
                "frame {:?}; a plan is in the robot base or the implant frame",
                plan.frame
            )));
        }
        if plan.points.is_empty() {
            return Err(at("no points".into()));
        }
        Ok(plan)
    }

    /// The plan as the link carries it: parameters and quantized points, refused when it is not
    /// in the robot base frame or a point cannot be carried (non-finite, out of range, bad flags).
    pub fn to_wire(&self) -> Result<(PlanParameters, Vec<QuantizedPoint>), String> {
        if self.frame != CoordinateFrame::Base {
            return Err(format!(
                "the plan is in the {:?} frame, not the robot base: plan again with `--calibration` (the implant's fiducial touches)",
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
            tool: ToolSpec {
                id: p.tool.id,
                tip_mm: p.tool.tip_mm.map(|v| v as f32),
            },
        };
        let points = self
            .points
            .iter()
            .enumerate()
            .map(|(i, q)| q.quantize().map_err(|e| format!("point {i}: {e:?}")))
            .collect::<Result<Vec<_>, _>>()?;
        Ok((parameters, points))
    }
}
