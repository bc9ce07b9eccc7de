//! The whole planner on a phantom, stage by stage: registration, contour, curve, projection,
//! toolpath, gap prediction, and the total, as medians over repeats: the `planning-stages`
//! table of `docs/planning.md`.
//!
//! Run: `cargo bench -p kerf-tests --bench planning` (repeats via `KERF_BENCH_REPEATS`, default 5;
//! bevel via `KERF_BENCH_FOLLOW_WALL=1`). The phantom is the default skull at 1 mm edges (about
//! 130k CT faces), a 0.5 mm defect scan (about 60k points) and a 3 mm implant slab.
//! `KERF_BENCH_SKULLFIX=068` plans that SkullFix case instead (`kerf_sim::real_case` from
//! `../shared/data/skulls`, as the study makes it: the complete skull's CT, a scan of some 600k
//! points, the implant 8 mm oversized), following the wall: the real-case stages.

use kerf_host::frames::{Ct, Rigid, Scan};
use kerf_host::mesh::TriMesh;
use kerf_host::plan::{PlanInputs, plan};
use kerf_host::toolpath::path::{BevelRule, PathParams};
use kerf_sim::phantom::DefectShape;
use kerf_sim::real_case::{RealCase, RealCaseParams};
use kerf_sim::specimen::Specimen;
use kerf_tests::documented::PLANNING_STAGES;
use std::path::PathBuf;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let repeats: usize = std::env::var("KERF_BENCH_REPEATS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let skullfix = std::env::var("KERF_BENCH_SKULLFIX").ok();
    let follow_wall =
        skullfix.is_some() || std::env::var("KERF_BENCH_FOLLOW_WALL").is_ok_and(|v| v == "1");
    let (ct, scan, implant, start) = match &skullfix {
        Some(name) => {
            let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/skulls");
            let case = RealCase::skullfix(&dir, name, &RealCaseParams::default())
                .unwrap_or_else(|e| panic!("SkullFix {name}: {e}"));
            (
                TriMesh::new(case.ct.vertices, case.ct.faces),
                TriMesh::new(case.scan.vertices, case.scan.faces),
                TriMesh::new(case.implant.vertices, case.implant.faces),
                case.start,
            )
        }
        None => {
            let case = Specimen::new(3, DefectShape::Irregular, 1.0, 0.5);
            (
                TriMesh::new(case.intact.vertices, case.intact.faces),
                TriMesh::new(case.scan.vertices, case.scan.faces),
                TriMesh::new(case.implant.0, case.implant.1),
                case.start,
            )
        }
    };
    let initial = Rigid::<Scan, Ct>::from_isometry(start);
    let inputs = PlanInputs::new(&ct, &scan, &implant, initial);
    let path_params = PathParams {
        bevel: if follow_wall {
            BevelRule::FollowWall
        } else {
            BevelRule::Fixed
        },
        ..Default::default()
    };
    println!(
        "planning bench ({}): CT {} faces, scan {} points, implant {} faces, {} repeats, bevel {:?}",
        skullfix.map_or("phantom".to_string(), |name| format!("SkullFix {name}")),
        ct.faces.len(),
        scan.vertices.len(),
        implant.faces.len(),
        repeats,
        path_params.bevel
    );
    let mut stages: Vec<[f64; 7]> = Vec::new();
    let mut points = 0;
    for _ in 0..repeats {
        let t = Instant::now();
        let p = plan(&inputs, &path_params).unwrap_or_else(|e| panic!("{e}"));
        let total = t.elapsed().as_secs_f64();
        let times = &p.report.times;
        points = p.points.len();
        stages.push([
            times.registration.total_s(),
            times.contour_s,
            times.curve_s,
            times.projection_s,
            times.toolpath_s,
            times.gap_s,
            total,
        ]);
    }
    println!("{points} toolpath points");
    println!("| stage | median |");
    println!("|---|---|");
    for (k, name) in PLANNING_STAGES.iter().enumerate() {
        let value = format!("{:.3} s", median(stages.iter().map(|s| s[k]).collect()));
        // The total row is bold, its figure too.
        let value = if name.starts_with("**") {
            format!("**{value}**")
        } else {
            value
        };
        println!("| {name} | {value} |");
    }
}
