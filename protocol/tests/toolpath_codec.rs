//! The toolpath point codec: every decoded point within the stated quantum, chunks self-contained,
//! the size budget met on a realistic contour, malformed chunk data refused.

mod support;

use kerf_protocol::link::frame::encode_host;
use kerf_protocol::link::toolpath::*;
use kerf_protocol::link::{HostMessage, MAX_FRAME_LEN, ToolpathChunk};
use proptest::prelude::*;
use support::{angle_deg, defect_contour, normalize};

fn roundtrip(points: &[QuantizedPoint], max_data: usize) -> Vec<QuantizedPoint> {
    let mut out = Vec::new();
    for chunk in ChunkEncoder::new(7, points, max_data) {
        assert_eq!(
            chunk.first_index as usize,
            out.len(),
            "chunks are consecutive"
        );
        for p in ChunkDecoder::new(&chunk) {
            out.push(p.expect("chunk decodes"));
        }
    }
    out
}

fn assert_within_quantum(original: &[ToolpathPoint], decoded: &[QuantizedPoint]) {
    assert_eq!(original.len(), decoded.len());
    for (i, (a, q)) in original.iter().zip(decoded).enumerate() {
        let b = q.dequantize();
        for k in 0..3 {
            let err = (a.position_mm[k] - b.position_mm[k]).abs();
            assert!(
                err <= POSITION_QUANTUM_MM / 2.0 + 1e-12,
                "point {i} axis {k}: {err} mm"
            );
        }
        let angle = angle_deg(normalize(a.axis), b.axis);
        assert!(
            angle <= AXIS_MAX_ERROR_DEG,
            "point {i}: axis error {angle} deg"
        );
        assert_eq!(a.flags, b.flags);
    }
}

fn quantize_all(points: &[ToolpathPoint]) -> Vec<QuantizedPoint> {
    points
        .iter()
        .map(|p| p.quantize().expect("quantizes"))
        .collect()
}

#[test]
fn realistic_contour_reproduces_every_point_within_the_quantum() {
    let path = defect_contour(2000, 0.2, 20.0);
    assert_within_quantum(&path, &roundtrip(&quantize_all(&path), 1024));
}

#[test]
fn realistic_contour_costs_at_most_eight_bytes_per_point_with_framing() {
    let path = quantize_all(&defect_contour(2000, 0.2, 20.0));
    let mut wire = 0;
    let mut buf = [0u8; MAX_FRAME_LEN + 1];
    for (seq, chunk) in ChunkEncoder::new(7, &path, 1024).enumerate() {
        wire += encode_host(seq as u32, &HostMessage::Chunk(chunk), None, &mut buf).unwrap();
    }
    let per_point = wire as f64 / path.len() as f64;
    assert!(per_point <= 8.0, "{per_point:.2} bytes per point");
}

#[test]
fn quantization_refuses_non_finite_out_of_range_and_zero_axis() {
    let ok = ToolpathPoint {
        position_mm: [1.0, 2.0, 3.0],
        axis: [0.0, 0.0, 1.0],
        flags: PointFlags::empty(),
    };
    assert!(ok.quantize().is_ok());
    let nan = ToolpathPoint {
        position_mm: [f64::NAN, 0.0, 0.0],
        ..ok
    };
    assert_eq!(nan.quantize(), Err(QuantizeError::NonFinite));
    let inf_axis = ToolpathPoint {
        axis: [f64::INFINITY, 0.0, 0.0],
        ..ok
    };
    assert_eq!(inf_axis.quantize(), Err(QuantizeError::NonFinite));
    let far = ToolpathPoint {
        position_mm: [3.0e6, 0.0, 0.0],
        ..ok
    };
    assert_eq!(far.quantize(), Err(QuantizeError::OutOfRange));
    let zero = ToolpathPoint {
        axis: [0.0; 3],
        ..ok
    };
    assert_eq!(zero.quantize(), Err(QuantizeError::ZeroAxis));
}

#[test]
fn chunk_with_missing_or_extra_bytes_is_refused() {
    let path = quantize_all(&defect_contour(50, 0.2, 20.0));
    let chunk = ChunkEncoder::new(1, &path, 1024).next().unwrap();
    assert_eq!(chunk.point_count, 50);
    let mut short = chunk.clone();
    short.data.pop();
    assert_eq!(
        ChunkDecoder::new(&short).last(),
        Some(Err(ChunkError::Truncated))
    );
    let mut long = chunk.clone();
    long.data.push(0).unwrap();
    assert_eq!(
        ChunkDecoder::new(&long).last(),
        Some(Err(ChunkError::TrailingBytes))
    );
    let overstated = ToolpathChunk {
        point_count: 51,
        ..chunk.clone()
    };
    assert_eq!(
        ChunkDecoder::new(&overstated).last(),
        Some(Err(ChunkError::Truncated))
    );
    let overflow = ToolpathChunk {
        point_count: 1,
        data: heapless::Vec::from_slice(&[0xff; 11]).unwrap(),
        ..chunk
    };
    assert_eq!(
        ChunkDecoder::new(&overflow).next(),
        Some(Err(ChunkError::Overflow))
    );
}

#[test]
fn plan_digest_changes_with_any_point_or_parameter() {
    use kerf_protocol::link::PlanParameters;
    let params = support::sample_parameters();
    let path = quantize_all(&defect_contour(100, 0.2, 20.0));
    let base = PlanDigest::of_plan(9, &params, &path);
    assert_eq!(
        base,
        PlanDigest::of_plan(9, &params, &path),
        "deterministic"
    );
    let mut moved = path.clone();
    moved[42].position[2] += 1;
    assert_ne!(base, PlanDigest::of_plan(9, &params, &moved));
    let faster = PlanParameters {
        feed_mm_s: 5.5,
        ..params
    };
    assert_ne!(base, PlanDigest::of_plan(9, &faster, &path));
    assert_ne!(base, PlanDigest::of_plan(10, &params, &path));
    assert_ne!(base, PlanDigest::of_plan(9, &params, &path[..99]));
}

fn unit_vector() -> impl Strategy<Value = [f64; 3]> {
    (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
        .prop_filter("not degenerate", |(x, y, z)| x * x + y * y + z * z > 1e-6)
        .prop_map(|(x, y, z)| normalize([x, y, z]))
}

fn point() -> impl Strategy<Value = ToolpathPoint> {
    (
        [-2000.0f64..2000.0, -2000.0f64..2000.0, -2000.0f64..2000.0],
        unit_vector(),
        0u8..16,
    )
        .prop_map(|(position_mm, axis, flags)| ToolpathPoint {
            position_mm,
            axis,
            flags: PointFlags::from_bits_retain(flags),
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Arbitrary points (no smoothness at all) still come back within the quantum.
    #[test]
    fn random_paths_reproduce_within_quantum(path in prop::collection::vec(point(), 1..300), max_data in 51usize..1024) {
        assert_within_quantum(&path, &roundtrip(&quantize_all(&path), max_data));
    }

    /// Every unit axis, including the lower hemisphere and the octahedral folds, is within the bound.
    #[test]
    fn axis_quantization_error_is_bounded(axis in unit_vector()) {
        let p = ToolpathPoint { position_mm: [0.0; 3], axis, flags: PointFlags::empty() };
        let back = p.quantize().unwrap().dequantize();
        prop_assert!(angle_deg(axis, back.axis) <= AXIS_MAX_ERROR_DEG);
    }

    /// Realistic contours of any size, spacing and bevel (perimeters up to 420 mm fit the 90 mm sphere).
    #[test]
    fn realistic_paths_reproduce_within_quantum(n in 3usize..3000, spacing in 0.05f64..2.0, bevel in 0.0f64..45.0) {
        prop_assume!(n as f64 * spacing <= 420.0);
        let path = defect_contour(n, spacing, bevel);
        assert_within_quantum(&path, &roundtrip(&quantize_all(&path), 1024));
    }

    /// Garbage chunk data never panics and never yields more points than declared.
    #[test]
    fn garbage_chunk_data_is_refused_or_bounded(data in prop::collection::vec(any::<u8>(), 0..1024), count in 0u16..200) {
        let chunk = ToolpathChunk { plan_id: 1, first_index: 0, point_count: count, data: heapless::Vec::from_slice(&data).unwrap() };
        let decoded: Vec<_> = ChunkDecoder::new(&chunk).collect();
        prop_assert!(decoded.len() <= usize::from(count) + 1);
    }
}

#[test]
fn point_flags_are_their_names_in_json_and_the_byte_in_postcard() {
    let point = ToolpathPoint {
        position_mm: [1.0, 2.0, 3.5],
        axis: [0.0, 0.0, 1.0],
        flags: PointFlags::CUTTING | PointFlags::PASS_START,
    };
    let json = serde_json::to_string(&point).unwrap();
    assert_eq!(
        json,
        r#"{"position_mm":[1.0,2.0,3.5],"axis":[0.0,0.0,1.0],"flags":["CUTTING","PASS_START"]}"#
    );
    assert_eq!(serde_json::from_str::<ToolpathPoint>(&json).unwrap(), point);
    // Read from a parsed value too (owned strings), and the byte is accepted.
    let value: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(
        serde_json::from_value::<ToolpathPoint>(value).unwrap(),
        point
    );
    let byte: PointFlags = serde_json::from_str("9").unwrap();
    assert_eq!(byte, PointFlags::CUTTING | PointFlags::PASS_START);
    // A name that is not a flag is refused with the name.
    let err = serde_json::from_str::<PointFlags>(r#"["CUTTING", "CUTING"]"#).unwrap_err();
    assert!(err.to_string().contains("CUTING"), "{err}");
    // postcard: one byte.
    let mut buf = [0u8; 4];
    assert_eq!(postcard::to_slice(&point.flags, &mut buf).unwrap(), [9]);
}
