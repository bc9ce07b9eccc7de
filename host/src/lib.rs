//! The Kerf planning host: everything that runs on the planning laptop.
//!
//! Modules are grouped by domain; the `kerf` binary is a thin command-line layer over them.
//! - [`frames`]: coordinate frames and frame-typed rigid transforms;
//! - [`budget`]: the error expected across the edge, and the clearance it needs;
//! - [`mesh`]: triangle meshes, their files and their hygiene;
//! - [`calibration`]: tool-tip pivot calibration and implant localization;
//! - [`sphere_fit`]: a sphere's centre and radius from points on it (fiducials in a scan);
//! - [`contour`]: the defect's outer edge from the registered scan and the intact CT;
//! - [`curve`]: the periodic closed curve through the defect contour;
//! - [`curvature`]: per-vertex mean curvature (cotangent Laplacian, quadric fit);
//! - [`spatial`]: nearest-neighbour search;
//! - [`stats`]: robust statistics;
//! - [`toolpath`]: projection onto the implant and the bevelled, cutter-compensated path;
//! - [`registration`]: scan-to-CT registration (landmarks, outer table, robust ICP);
//! - [`gap`]: the predicted gap between the planned cut and the defect;
//! - [`plan`]: the whole planning pipeline, from models to a toolpath in the robot base;
//! - [`plan_summary`]: what `kerf plan` prints about a plan, its warnings apart;
//! - [`appliance_limits`]: whether a plan fits the appliance's published limits, before sending;
//! - [`link_key`]: creating the pre-shared link key file;
//! - [`link_client`]: the host's end of the kerf link (handshake, requests, plans, status);
//! - [`operate`]: operating the appliance over the link (reset to idle, arm, follow a cut);
//! - [`report`]: `report.html`, the figures of a plan and its cut;
//! - [`report_scene`]: its interactive 3D view (the scene as JSON, the three.js viewer inlined);
//! - [`review`]: the page of a plan, refused or not, and of its cut, from the plan's outputs.
#![warn(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

pub mod appliance_limits;
pub mod budget;
pub mod calibration;
pub mod contour;
pub mod curvature;
pub mod curve;
pub mod frames;
pub mod gap;
pub mod link_client;
pub mod link_key;
pub mod mesh;
pub mod operate;
pub mod plan;
pub mod plan_summary;
pub mod registration;
pub mod report;
pub mod report_scene;
mod report_view;
pub mod review;
pub mod spatial;
pub mod sphere_fit;
pub mod stats;
pub mod toolpath;
