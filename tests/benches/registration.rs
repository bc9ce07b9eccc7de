//! Registration figures on the peer harness's phantoms (`shared/peers/make_phantom.py`), side by side
//! with the peers' own table when it is there.
//!
//! Run: `cargo bench -p kerf-tests --bench registration` after the peer harness has made its
//! phantoms and tables (`shared/peers/run_all.sh`: `$PEERS_DIR/data/p100k`, `$PEERS_DIR/data/p1m`,
//! their `icp_results_init2.json` and sweeps; PEERS_DIR defaults to `~/kerf-peers`). Each case is
//! timed `KERF_BENCH_REPEATS` times (default 3); medians are printed. Options through the
//! environment: `KERF_BENCH_CASES=p100k,p1m`, `KERF_BENCH_SWEEP=10` (random starts at
//! 3 deg / 3 mm and 5 deg / 5 mm). At the end it prints `docs/registration.md`'s
//! `registration-peers` table (the 1M-face phantom, Kerf's rows beside the peers' from their
//! JSON) and, with the sweep, its `random-starts` table (the rows
//! `kerf_tests::documented::{REGISTRATION_PEERS, RANDOM_STARTS}`).

mod peers;

use kerf_host::frames::{Ct, Rigid, Scan};
use kerf_host::mesh::io::{LoadOptions, load};
use kerf_host::registration::icp::IcpParams;
use kerf_host::registration::{OuterTableRule, register};
use kerf_tests::documented::{RANDOM_STARTS, REGISTRATION_PEERS};
use nalgebra::{Matrix4, Point3, Vector3};
use std::collections::BTreeMap;
use std::path::Path;

/// One registration's figures: total time (s), rotation error (deg), worst error at the defect
/// edge (mm).
type Figures = (f64, f64, f64);

/// The peers' methods in the `registration-peers` table's rows after Kerf's two, by their key
/// in the harness's JSON.
const PEER_METHODS: [&str; 4] = ["o3d_p2l", "sg_gicp", "sg_vgicp", "ml_icp"];

/// The peers in the `random-starts` table's columns after Kerf's two, by key.
const SWEEP_METHODS: [&str; 3] = ["o3d_p2l", "sg_vgicp", "sg_gicp"];

/// The random starts: degrees and mm.
const STARTS: [(f64, f64); 2] = [(3.0, 3.0), (5.0, 5.0)];

fn matrix(v: &serde_json::Value) -> Matrix4<f64> {
    Matrix4::from_fn(|i, j| v[i][j].as_f64().unwrap_or(f64::NAN))
}

fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Rotation error (deg) and target registration error at the true contour (mean, max mm).
fn errors(
    estimate: &Rigid<Scan, Ct>,
    truth: &Rigid<Scan, Ct>,
    contour: &[Point3<f64>],
) -> (f64, f64, f64) {
    let rot = (estimate.isometry().rotation * truth.isometry().rotation.inverse())
        .angle()
        .to_degrees();
    let d: Vec<f64> = contour
        .iter()
        .map(|c| (estimate.apply(&truth.inverse().apply(c)) - c).norm())
        .collect();
    (
        rot,
        d.iter().sum::<f64>() / d.len() as f64,
        d.iter().copied().fold(0.0, f64::max),
    )
}

/// The truth perturbed by `deg` / `mm` about the scan centroid (CT frame), seeded.
fn perturbed(
    truth: &Rigid<Scan, Ct>,
    centre: &Point3<f64>,
    deg: f64,
    mm: f64,
    seed: u64,
) -> Rigid<Scan, Ct> {
    Rigid::from_isometry(kerf_sim::initial_pose::perturb(
        truth.isometry(),
        centre,
        deg,
        mm,
        seed,
    ))
}

fn main() {
    let peers = peers::peers_dir();
    let repeats: usize = peers::env_number("KERF_BENCH_REPEATS", 3);
    let sweep: u64 = peers::env_number("KERF_BENCH_SWEEP", 0);
    // Kerf's figures per case and outer-table rule, and its random starts per case and start.
    let mut kerf: BTreeMap<(String, bool), Figures> = BTreeMap::new();
    let mut starts: BTreeMap<(String, usize), String> = BTreeMap::new();
    for case in peers::cases("p100k,p1m") {
        let dir = peers.join("data").join(&case);
        if !dir.join("ct.ply").exists() {
            println!(
                "{case}: no phantom at {} (see shared/peers/README.md)",
                dir.display()
            );
            continue;
        }
        let t = std::time::Instant::now();
        let ct =
            load(&dir.join("ct.ply"), LoadOptions::SURFACE_MM).unwrap_or_else(|e| panic!("{e}"));
        let scan =
            load(&dir.join("scan.ply"), LoadOptions::SURFACE_MM).unwrap_or_else(|e| panic!("{e}"));
        let load_s = t.elapsed().as_secs_f64();
        let truth = Rigid::<Scan, Ct>::from_matrix(&matrix(
            &read_json(&dir.join("gt_transform.json"))["T_scan_to_ct"],
        ))
        .expect("rigid truth");
        let init = Rigid::<Scan, Ct>::from_matrix(&matrix(
            &read_json(&dir.join("init.json"))["T_init_scan_to_ct"],
        ))
        .expect("rigid init");
        let contour: Vec<Point3<f64>> = read_json(&dir.join("contour.json"))["outer_contour"]
            .as_array()
            .expect("outer_contour")
            .iter()
            .map(|p| {
                Point3::new(
                    p[0].as_f64().unwrap_or(f64::NAN),
                    p[1].as_f64().unwrap_or(f64::NAN),
                    p[2].as_f64().unwrap_or(f64::NAN),
                )
            })
            .collect();
        println!(
            "\n{case}: CT {} faces / {} vertices, scan {} points; load {load_s:.2} s; start from init.json",
            ct.faces.len(),
            ct.vertices.len(),
            scan.vertices.len()
        );
        println!(
            "{:<24} {:>5} {:>9} {:>9} {:>9} {:>8} {:>9} {:>9} {:>10} {:>10}",
            "kerf rule",
            "iters",
            "outer_s",
            "prep_s",
            "icp_s",
            "total_s",
            "rms_mm",
            "rot_deg",
            "TREc_mean",
            "TREc_max"
        );
        // Ground truth by construction: vertices [0, nv) are the outer table, [nv, 2 nv) the inner one,
        // the rest the defect wall (make_phantom.py's layout).
        let cj = read_json(&dir.join("contour.json"));
        let nv = (cj["inner_contour_vertex_ids"][0].as_u64().unwrap_or(0)
            - cj["outer_contour_vertex_ids"][0].as_u64().unwrap_or(0)) as usize;
        for rule in [OuterTableRule::Visibility, OuterTableRule::Seed] {
            let mut times = kerf_host::registration::StageTimes::default();
            let mask = kerf_host::registration::select_outer_table(&ct, rule, &mut times)
                .unwrap_or_else(|e| panic!("{e}"));
            let outer_lost = (0..nv).filter(|&i| !mask[i]).count();
            let inner_left = (nv..2 * nv).filter(|&i| mask[i]).count();
            let wall_kept = (2 * nv..mask.len()).filter(|&i| mask[i]).count();
            println!(
                "outer table {rule:?}: keeps {} of {} vertices; outer lost {:.3} % ({outer_lost}), inner left {:.3} % ({inner_left}), wall kept {wall_kept} of {}",
                mask.iter().filter(|&&k| k).count(),
                mask.len(),
                100.0 * outer_lost as f64 / nv as f64,
                100.0 * inner_left as f64 / nv as f64,
                mask.len() - 2 * nv
            );
        }
        let params = IcpParams::default();
        for rule in [OuterTableRule::Visibility, OuterTableRule::Seed] {
            let mut runs = Vec::new();
            for _ in 0..repeats {
                runs.push(
                    register(&ct, &scan, init, rule, &params)
                        .unwrap_or_else(|e| panic!("{case} {rule:?}: {e}")),
                );
            }
            let r = &runs[0];
            let (rot, mean, max) = errors(&r.icp.transform, &truth, &contour);
            let m = |f: fn(&kerf_host::registration::StageTimes) -> f64| {
                peers::median(runs.iter().map(|r| f(&r.times)).collect())
            };
            kerf.insert(
                (case.clone(), rule == OuterTableRule::Seed),
                (m(|t| t.total_s()), rot, max),
            );
            println!(
                "{:<24} {:>5} {:>9.3} {:>9.3} {:>9.3} {:>8.3} {:>9.4} {:>9.4} {:>10.4} {:>10.4}",
                format!("{rule:?} ({} pts)", r.outer_table_vertices),
                r.icp.iterations,
                m(|t| t.ct_normals_s + t.outer_table_s),
                m(|t| t.scan_normals_s + t.target_index_s),
                m(|t| t.icp_s),
                m(|t| t.total_s()),
                r.icp.rms_mm,
                rot,
                mean,
                max
            );
        }
        let peer_table = peers.join("logs").join(format!("icp_{case}_init2.txt"));
        if let Ok(text) = std::fs::read_to_string(&peer_table) {
            println!("peers, same inputs ({}):", peer_table.display());
            for line in text.lines().filter(|l| {
                l.starts_with("o3d_p2l")
                    || l.starts_with("sg_")
                    || l.starts_with("ml_icp ")
                    || l.starts_with("method")
            }) {
                println!("  {line}");
            }
        }
        if sweep > 0 {
            let centre = Point3::from(
                scan.vertices
                    .iter()
                    .map(|p| truth.apply(p).coords)
                    .sum::<Vector3<f64>>()
                    / scan.vertices.len() as f64,
            );
            for (k, (deg, mm)) in STARTS.into_iter().enumerate() {
                let (mut within_half, mut within_twentieth, mut worst, mut times) =
                    (0, 0, 0.0f64, Vec::new());
                for seed in 0..sweep {
                    let start = perturbed(&truth, &centre, deg, mm, seed + 1);
                    if let Ok(r) = register(&ct, &scan, start, OuterTableRule::Visibility, &params)
                    {
                        let (_, _, max) = errors(&r.icp.transform, &truth, &contour);
                        worst = worst.max(max);
                        within_half += usize::from(max < 0.5);
                        within_twentieth += usize::from(max < 0.05);
                        times.push(r.times.total_s());
                    }
                }
                println!(
                    "random starts {deg} deg / {mm} mm: {within_half}/{sweep} with TREc_max < 0.5 mm (the peers' criterion), \
                     {within_twentieth}/{sweep} < 0.05 mm; worst {worst:.4} mm; median total {:.3} s",
                    if times.is_empty() {
                        f64::NAN
                    } else {
                        peers::median(times)
                    }
                );
                starts.insert(
                    (case.clone(), k),
                    format!("{within_half}/{sweep} (worst {worst:.4} mm)"),
                );
            }
        }
    }
    peers_table(&peers, &kerf);
    if sweep > 0 {
        starts_table(&peers, &starts);
    }
}

/// `docs/registration.md`'s `registration-peers` table: Kerf's two rules and the peers on the
/// 1M-face phantom, from the peers' `icp_results_init2.json` (the same start, `init.json`).
fn peers_table(peers: &Path, kerf: &BTreeMap<(String, bool), Figures>) {
    let path = peers.join("data/p1m/icp_results_init2.json");
    let Ok(text) = std::fs::read_to_string(&path) else {
        println!(
            "\nno peer results at {} (run shared/peers/run_all.sh)",
            path.display()
        );
        return;
    };
    let results: serde_json::Value =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let peer = |key: &str| -> Option<Figures> {
        let r = &results["results"][key];
        Some((
            r["total_s"].as_f64()?,
            r["rot_err_deg"].as_f64()?,
            r["tre_contour_max"].as_f64()?,
        ))
    };
    let rows: Vec<Option<Figures>> = [false, true]
        .iter()
        .map(|&seed| kerf.get(&("p1m".to_string(), seed)).copied())
        .chain(PEER_METHODS.iter().map(|m| peer(m)))
        .collect();
    println!(
        "\n| tool | total time (prep + ICP) | rotation error | worst error at the defect edge |"
    );
    println!("|---|---|---|---|");
    for (k, (label, row)) in REGISTRATION_PEERS.iter().zip(rows).enumerate() {
        let cells = row.map_or(
            ["–".to_string(), "–".into(), "–".into()],
            |(t, r, e)| {
                [
                    format!("{t:.3} s"),
                    format!("{r:.4} deg"),
                    format!("{e:.4} mm"),
                ]
            },
        );
        peers::print_row(label, &cells, k == 0);
    }
}

/// `docs/registration.md`'s `random-starts` table: Kerf's random starts on both phantoms beside
/// the peers' sweeps on the 100k-face one (`icp_sweep.py`'s `summary.json`, `--ct-target all`).
fn starts_table(peers: &Path, starts: &BTreeMap<(String, usize), String>) {
    println!("\n| {} |", RANDOM_STARTS.join(" | "));
    println!("|{}", "---|".repeat(RANDOM_STARTS.len()));
    for (k, (deg, mm)) in STARTS.into_iter().enumerate() {
        let summary = peers.join(format!("data/p100k/sweep_d{deg}_m{mm}_all/summary.json"));
        let sweep: Option<serde_json::Value> = std::fs::read_to_string(&summary)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok());
        let mut cells: Vec<String> = ["p100k", "p1m"]
            .iter()
            .map(|c| {
                starts
                    .get(&(c.to_string(), k))
                    .cloned()
                    .unwrap_or("–".into())
            })
            .collect();
        cells.extend(SWEEP_METHODS.iter().map(|m| {
            sweep
                .as_ref()
                .and_then(|s| {
                    let x = &s["summary"][m];
                    let n = x["n"].as_f64()?;
                    Some(format!("{:.0}/{n:.0}", x["success"].as_f64()? * n))
                })
                .unwrap_or_else(|| format!("– (no {})", summary.display()))
        }));
        println!("| {deg} deg / {mm} mm | {} |", cells.join(" | "));
    }
}
