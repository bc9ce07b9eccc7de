//! Mean-curvature figures on the peer harness's phantoms against their analytic truth
//! (`ct_H_true.npy`), with the peers' table beside them when it is there.
//!
//! Run: `cargo bench -p kerf-tests --bench curvature` after generating the phantoms as
//! `shared/peers/README.md` says (default case `p1m_jit`: 1M faces, `--mesh-jitter 0.3`). Cases via
//! `KERF_BENCH_CASES`, repeats via `KERF_BENCH_REPEATS` (default 3; medians). Each estimate is also
//! written as `DIR/curv/kerf_<method>.npy` for `curvature_peers.py --compare`. At the end it prints
//! `docs/registration.md`'s `curvature-peers` table for `p1m_jit`: Kerf's two methods beside the
//! peers' from their `curv/curvature_report.json` (the rows
//! `kerf_tests::documented::CURVATURE_PEERS`).

mod peers;

use kerf_host::curvature::{cotangent, quadric};
use kerf_host::mesh::io::{LoadOptions, load};
use kerf_tests::documented::CURVATURE_PEERS;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// A method's figures: median time (s), median and 95th-percentile relative error.
type Figures = (f64, f64, f64);

/// The case the documented table is measured on.
const DOCUMENTED_CASE: &str = "p1m_jit";

/// The peers in the `curvature-peers` table's rows after Kerf's two, by their keys in the
/// harness's report (a row of two keys shows both times).
const PEER_METHODS: [&[&str]; 3] = [&["igl_pc"], &["igl_cot", "ml_mean"], &["pv_mean"]];

/// Reads a little-endian float64 .npy vector.
fn read_npy(path: &Path) -> Vec<f64> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(
        &bytes[..6],
        b"\x93NUMPY",
        "{}: not a .npy file",
        path.display()
    );
    let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = String::from_utf8_lossy(&bytes[10..10 + header_len]);
    assert!(
        header.contains("'<f8'"),
        "{}: expected little-endian float64, header {header}",
        path.display()
    );
    bytes[10 + header_len..]
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
        .collect()
}

/// Writes a little-endian float64 .npy vector.
fn write_npy(path: &Path, values: &[f64]) {
    let mut header = format!(
        "{{'descr': '<f8', 'fortran_order': False, 'shape': ({},), }}",
        values.len()
    );
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((header.len() as u16).to_le_bytes());
    out.extend(header.as_bytes());
    values.iter().for_each(|v| out.extend(v.to_le_bytes()));
    std::fs::write(path, out).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
}

fn main() {
    let peers = peers::peers_dir();
    let repeats: usize = peers::env_number("KERF_BENCH_REPEATS", 3);
    let mut kerf: BTreeMap<&str, Figures> = BTreeMap::new();
    for case in peers::cases(DOCUMENTED_CASE) {
        let dir = peers.join("data").join(&case);
        if !dir.join("ct_H_true.npy").exists() {
            println!(
                "{case}: no phantom at {} (see shared/peers/README.md)",
                dir.display()
            );
            continue;
        }
        let mesh =
            load(&dir.join("ct.ply"), LoadOptions::SURFACE_MM).unwrap_or_else(|e| panic!("{e}"));
        let truth = read_npy(&dir.join("ct_H_true.npy"));
        assert_eq!(truth.len(), mesh.vertices.len());
        println!(
            "\n{case}: {} faces, {} vertices; median relative error over vertices with an analytic truth",
            mesh.faces.len(),
            mesh.vertices.len()
        );
        println!(
            "{:<22} {:>10} {:>14} {:>14} {:>12}",
            "kerf method", "median_s", "median_rel_err", "p95_rel_err", "undefined"
        );
        let _ = std::fs::create_dir_all(dir.join("curv"));
        let every_vertex: Vec<usize> = (0..mesh.vertices.len()).collect();
        let methods: [(&str, &dyn Fn() -> Vec<f64>); 2] = [
            ("quadric", &|| {
                quadric::mean_curvature(&mesh, &every_vertex, &quadric::QuadricParams::default())
            }),
            ("cotangent", &|| cotangent::mean_curvature(&mesh)),
        ];
        for (name, method) in methods {
            let mut times = Vec::new();
            let mut h = Vec::new();
            for _ in 0..repeats {
                let t = Instant::now();
                h = method();
                times.push(t.elapsed().as_secs_f64());
            }
            let rel: Vec<f64> = h
                .iter()
                .zip(&truth)
                .filter(|(_, t)| t.is_finite() && t.abs() > 0.0)
                .map(|(h, t)| {
                    if h.is_finite() {
                        (h - t).abs() / t.abs()
                    } else {
                        f64::INFINITY
                    }
                })
                .collect();
            let mut sorted = rel.clone();
            sorted.sort_by(f64::total_cmp);
            let p95 = sorted
                .get(sorted.len() * 95 / 100)
                .copied()
                .unwrap_or(f64::NAN);
            let figures = (peers::median(times), peers::median(rel), p95);
            if case == DOCUMENTED_CASE {
                kerf.insert(name, figures);
            }
            println!(
                "{name:<22} {:>10.3} {:>13.4}% {:>13.4}% {:>12}",
                figures.0,
                100.0 * figures.1,
                100.0 * figures.2,
                h.iter().filter(|v| !v.is_finite()).count()
            );
            write_npy(&dir.join("curv").join(format!("kerf_{name}.npy")), &h);
        }
        let peer_table = peers.join("logs").join(format!("curv_{case}.txt"));
        if let Ok(text) = std::fs::read_to_string(&peer_table) {
            println!("peers, same mesh ({}):", peer_table.display());
            let mut show = false;
            for line in text.lines() {
                if line.starts_with("method") || line.starts_with("vs analytic truth") {
                    show = true;
                }
                if show && !line.trim().is_empty() {
                    println!("  {line}");
                }
            }
        }
    }
    if !kerf.is_empty() {
        peers_table(&peers, &kerf);
    }
}

/// `docs/registration.md`'s `curvature-peers` table on the documented case.
fn peers_table(peers: &Path, kerf: &BTreeMap<&str, Figures>) {
    let path = peers
        .join("data")
        .join(DOCUMENTED_CASE)
        .join("curv/curvature_report.json");
    let report: Option<serde_json::Value> = std::fs::read_to_string(&path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    println!("\n| method | time | median relative error | p95 relative error |");
    println!("|---|---|---|---|");
    let percent = |v: f64| format!("{:.3} %", 100.0 * v);
    for (k, label) in CURVATURE_PEERS.iter().enumerate() {
        let cells = match k {
            0 | 1 => kerf
                .get(["quadric", "cotangent"][k])
                .map(|&(t, median, p95)| [format!("{t:.3} s"), percent(median), percent(p95)]),
            _ => report.as_ref().and_then(|r| {
                let keys = PEER_METHODS[k - 2];
                let times: Option<Vec<String>> = keys
                    .iter()
                    .map(|m| r["seconds"][m].as_f64().map(|t| format!("{t:.2} s")))
                    .collect();
                let median = r["vs_truth"]["all_smooth"][keys[0]]["median_rel_err"].as_f64()?;
                Some([times?.join(" / "), percent(median), String::new()])
            }),
        };
        let cells = cells.unwrap_or_else(|| ["–".into(), "–".into(), "–".into()]);
        peers::print_row(label, &cells, k == 0);
    }
}
