//! Prints the kerf-link toolpath figures: bytes per point on the wire (framing included) for a closed
//! 2,000-point contour at 0.2 mm spacing, encode and decode throughput, the time to send the plan at
//! 115200 baud, and FRI datagram decode/encode times: the `link-codec` table of `docs/link.md`.
//!
//! Run: `cargo bench -p kerf-tests --bench link_codec`. Times are medians of repeated runs.

// The contour the protocol's own tests use.
#[path = "../../protocol/tests/support/mod.rs"]
mod support;

use kerf_protocol::fri::{self, FriVersion, MonitoringMessage};
use kerf_protocol::link::toolpath::{ChunkDecoder, ChunkEncoder, PlanDigest, QuantizedPoint};
use kerf_protocol::link::*;
use kerf_tests::documented::LINK_CODEC;
use std::hint::black_box;
use std::time::{Duration, Instant};

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

fn time<F: FnMut()>(runs: usize, mut f: F) -> Duration {
    median(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed()
            })
            .collect(),
    )
}

/// Every frame of a plan transfer: header, chunks, signed commit.
fn plan_frames(points: &[QuantizedPoint], key: &LinkKey) -> Vec<Vec<u8>> {
    let digest = PlanDigest::of_plan(1, &support::sample_parameters(), points);
    let mut messages = vec![HostMessage::PlanHeader(PlanHeader {
        plan_id: 1,
        point_count: points.len() as u32,
        parameters: support::sample_parameters(),
        digest,
    })];
    messages.extend(ChunkEncoder::new(1, points, CHUNK_DATA_MAX).map(HostMessage::Chunk));
    let commit = HostMessage::Commit(PlanRef { plan_id: 1, digest });
    let mut buf = [0u8; MAX_FRAME_LEN + 1];
    let mut frames: Vec<Vec<u8>> = messages
        .iter()
        .enumerate()
        .map(|(seq, m)| {
            let n = encode_host(seq as u32, m, None, &mut buf).expect("encodes");
            buf[..n].to_vec()
        })
        .collect();
    let n = encode_host(frames.len() as u32, &commit, Some((key, 1)), &mut buf).expect("encodes");
    frames.push(buf[..n].to_vec());
    frames
}

fn main() {
    let contour = support::defect_contour(2000, 0.2, 20.0);
    let points: Vec<QuantizedPoint> = contour
        .iter()
        .map(|p| p.quantize().expect("quantizes"))
        .collect();
    let key = LinkKey::from_bytes([7; 32]);

    let mut buf = [0u8; MAX_FRAME_LEN + 1];
    let chunk_bytes: usize = ChunkEncoder::new(1, &points, CHUNK_DATA_MAX)
        .enumerate()
        .map(|(seq, c)| {
            encode_host(seq as u32, &HostMessage::Chunk(c), None, &mut buf).expect("encodes")
        })
        .sum();
    let frames = plan_frames(&points, &key);
    let plan_bytes: usize = frames.iter().map(Vec::len).sum();
    let plan_per_point = plan_bytes as f64 / 2000.0;
    // 8N1 serial: ten bit times per byte.
    let on_the_wire = |bytes: f64| bytes * 10.0 / 115_200.0;
    let mut values = vec![
        format!("{:.2}", chunk_bytes as f64 / 2000.0),
        format!(
            "{plan_per_point:.2} (naive f64: 48, {:.1}x more)",
            48.0 / plan_per_point
        ),
        format!(
            "{:.2} s on the wire (naive f64: {:.2} s)",
            on_the_wire(plan_bytes as f64),
            on_the_wire(2000.0 * 48.0)
        ),
    ];

    let runs = 201;
    let encode = time(runs, || {
        let q: Vec<QuantizedPoint> = contour
            .iter()
            .map(|p| p.quantize().expect("quantizes"))
            .collect();
        black_box(plan_frames(black_box(&q), &key));
    });
    let decode = time(runs, || {
        let mut reader = FrameReader::<MAX_FRAME_LEN>::new();
        let mut n = 0usize;
        for frame in &frames {
            for &b in frame {
                if let Some(Ok(body)) = reader.push(b)
                    && let Ok(HostFrame {
                        message: HostMessage::Chunk(c),
                        ..
                    }) = decode_body::<HostFrame>(body)
                {
                    n += ChunkDecoder::new(&c).filter(Result::is_ok).count();
                }
            }
        }
        assert_eq!(n, 2000);
    });
    let mpts = |d: Duration| 2000.0 / d.as_secs_f64() / 1e6;
    for median in [encode, decode] {
        values.push(format!(
            "{:.0} µs per plan ({:.1} M points/s)",
            median.as_secs_f64() * 1e6,
            mpts(median)
        ));
    }

    // The first controller-to-client datagram of KUKA's SDK capture; the row is the table's, so a
    // missing or unreadable capture stops the bench rather than leave the row out.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/fri/fri27_capture.jsonl");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (the FRI capture the last row times)",
            path.display()
        )
    });
    let first: serde_json::Value = text
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("a JSON line"))
        .find(|v| v["dir"] == "ctrl->client")
        .expect("a controller-to-client datagram in the capture");
    let hex = first["hex"].as_str().expect("its hex");
    let datagram: Vec<u8> = (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex digits"))
        .collect();
    let decode = time(10_001, || {
        black_box(
            fri::decode::<MonitoringMessage>(FriVersion::V2, black_box(&datagram))
                .expect("decodes"),
        );
    });
    let message: MonitoringMessage = fri::decode(FriVersion::V2, &datagram).expect("decodes");
    let mut out = [0u8; fri::MAX_DATAGRAM_LEN];
    let encode = time(10_001, || {
        black_box(fri::encode(FriVersion::V2, black_box(&message), &mut out).expect("encodes"));
    });
    values.push(format!(
        "{} B: decode {:.1} µs, encode {:.1} µs",
        datagram.len(),
        decode.as_secs_f64() * 1e6,
        encode.as_secs_f64() * 1e6
    ));
    assert_eq!(values.len(), LINK_CODEC.len(), "a value for every row");
    println!("| figure | value |");
    println!("|---|---|");
    for (figure, value) in LINK_CODEC.iter().zip(&values) {
        println!("| {figure} | {value} |");
    }
}
