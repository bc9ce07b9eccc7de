//! Whether a plan fits the appliance it is about to be sent to: [`check_fits`] against the
//! appliance's published limits (its `Welcome`). The plan file itself is
//! [`kerf_protocol::link::plan_file`].

use kerf_protocol::link::message::{Capabilities, PlanParameters};

/// Whether a plan on the wire fits the appliance's published limits (its `Welcome`): the tool,
/// the cutter, the feed, the spindle speed, the depth and the number of points; what does not, in
/// words, so that nothing is sent that the appliance would refuse for its configuration.
pub fn check_fits(
    parameters: &PlanParameters,
    points: usize,
    capabilities: &Capabilities,
) -> Result<(), String> {
    let (plan, mounted) = (&parameters.tool, &capabilities.tool);
    let off = plan.tip_offset_sq(mounted).sqrt();
    let mut misfits = Vec::new();
    if plan.id != mounted.id {
        misfits.push(format!(
            "it was made for tool {}, the appliance has tool {} mounted",
            plan.id, mounted.id
        ));
    }
    let within = off <= f64::from(capabilities.tool_tip_tolerance_mm);
    if !within {
        misfits.push(format!(
            "its tool tip {:?} mm lies {off:.2} mm from the mounted tool's {:?} mm (tolerance {} mm)",
            plan.tip_mm, mounted.tip_mm, capabilities.tool_tip_tolerance_mm
        ));
    }
    if (parameters.cutter_radius_mm - capabilities.cutter_radius_mm).abs() > 0.01 {
        misfits.push(format!(
            "its cutter radius is {} mm, the mounted cutter's {} mm",
            parameters.cutter_radius_mm, capabilities.cutter_radius_mm
        ));
    }
    if parameters.feed_mm_s > capabilities.max_feed_mm_s {
        misfits.push(format!(
            "its feed {} mm/s is above the appliance's {} mm/s",
            parameters.feed_mm_s, capabilities.max_feed_mm_s
        ));
    }
    let [low, high] = capabilities.spindle_rpm;
    if !(low..=high).contains(&parameters.spindle_rpm) {
        misfits.push(format!(
            "its spindle speed {} rpm is outside the spindle's {low} to {high} rpm",
            parameters.spindle_rpm
        ));
    }
    if parameters.cut_depth_mm > capabilities.max_depth_mm {
        misfits.push(format!(
            "its depth {} mm is beyond the appliance's {} mm",
            parameters.cut_depth_mm, capabilities.max_depth_mm
        ));
    }
    if points > capabilities.max_points as usize {
        misfits.push(format!(
            "its {points} points exceed the appliance's store of {}",
            capabilities.max_points
        ));
    }
    if misfits.is_empty() {
        Ok(())
    } else {
        Err(format!(
            "the plan does not fit this appliance: {}; nothing was sent",
            misfits.join("; ")
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kerf_protocol::link::message::{ToolSpec, WorkEnvelope};

    fn capabilities() -> Capabilities {
        Capabilities {
            max_points: 100,
            max_frame_len: 1024,
            envelope: WorkEnvelope {
                min_mm: [0.0; 3],
                max_mm: [1.0; 3],
            },
            max_feed_mm_s: 10.0,
            spindle_rpm: [5_000, 40_000],
            max_tilt_deg: 60.0,
            max_depth_mm: 12.0,
            cutter_radius_mm: 1.0,
            max_segment_mm: 1.0,
            tool: ToolSpec {
                id: 1,
                tip_mm: [0.0, 0.0, 150.0],
            },
            tool_tip_tolerance_mm: 0.5,
        }
    }

    /// The reference plan, its tool tip 0.2 mm off the mounted one (a calibration's scatter).
    fn parameters() -> PlanParameters {
        PlanParameters {
            tool: ToolSpec {
                id: 1,
                tip_mm: [0.1, -0.1, 150.15],
            },
            ..kerf_sim::plans::parameters(4.0)
        }
    }

    #[test]
    fn a_plan_for_the_mounted_tool_fits_and_one_for_another_is_refused_before_sending() {
        let caps = capabilities();
        assert_eq!(check_fits(&parameters(), 100, &caps), Ok(()));
        let longer = PlanParameters {
            tool: ToolSpec {
                id: 1,
                tip_mm: [0.0, 0.0, 160.0],
            },
            ..parameters()
        };
        let why = check_fits(&longer, 100, &caps).unwrap_err();
        assert!(why.contains("lies 10.00 mm from"), "{why}");
        let other = PlanParameters {
            tool: ToolSpec {
                id: 2,
                ..parameters().tool
            },
            feed_mm_s: 12.0,
            ..parameters()
        };
        let why = check_fits(&other, 101, &caps).unwrap_err();
        for part in ["made for tool 2", "feed 12 mm/s", "101 points"] {
            assert!(why.contains(part), "{why}");
        }
    }
}
