//! Mean-curvature figures on the peer harness's phantoms against their analytic truth
//! (`ct_H_true.npy`), with the peers' table beside them when it is there.
//!
//! Run: `cargo bench -p kerf-host --bench curvature` after generating the phantoms as
//! `shared/peers/README.md` says (default case `p1m_jit`: 1M faces, `--mesh-jitter 0.3`). Cases via
//! `KERF_BENCH_CASES`, repeats via `KERF_BENCH_REPEATS` (default 3; medians). Each estimate is also
//! written as `DIR/curv/kerf_<method>.npy` for `curvature_peers.py --compare`.

mod peers;

use kerf_host::curvature::{cotangent, quadric};
use kerf_host::mesh::io::{LoadOptions, load};
use std::path::Path;
use std::time::Instant;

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
    for case in peers::cases("p1m_jit") {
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
        let methods: [(&str, &dyn Fn() -> Vec<f64>); 2] = [
            ("quadric", &|| {
                quadric::mean_curvature(&mesh, &quadric::QuadricParams::default())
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
            println!(
                "{name:<22} {:>10.3} {:>13.4}% {:>13.4}% {:>12}",
                peers::median(times),
                100.0 * peers::median(rel),
                100.0 * p95,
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
}
