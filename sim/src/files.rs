//! What the simulators write for the programs under test: binary PLY meshes, the specimen's
//! ground truth and landmark pairs as JSON, the robot's trajectory as CSV; and the binary PLY
//! meshes they read (the shipped CT models). The formats are the interface (as the wire formats
//! are); nothing here is shared with the host's readers.

use std::io::{self, Write};
use std::path::Path;

use nalgebra::{Isometry3, Point3, Vector3};

use crate::cut::CutterPose;
use crate::scanner::Surface;
use serde::Serialize;

/// Writes a binary little-endian PLY with float positions and int faces.
pub fn write_ply(path: &Path, vertices: &[Point3<f64>], faces: &[[u32; 3]]) -> io::Result<()> {
    let mut out = io::BufWriter::new(std::fs::File::create(path)?);
    write!(
        out,
        "ply\nformat binary_little_endian 1.0\ncomment kerf-sim\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar int vertex_indices\nend_header\n",
        vertices.len(),
        faces.len()
    )?;
    for v in vertices {
        for c in [v.x, v.y, v.z] {
            out.write_all(&(c as f32).to_le_bytes())?;
        }
    }
    for f in faces {
        out.write_all(&[3u8])?;
        for &i in f {
            out.write_all(&(i as i32).to_le_bytes())?;
        }
    }
    out.flush()
}

/// Reads a binary little-endian PLY's vertex positions (`float` or `double` x, y, z first) and
/// triangles (`list uchar int|uint`), as the shipped SkullFix meshes and [`write_ply`] store them.
pub fn read_ply(path: &Path) -> io::Result<Surface> {
    let bytes = std::fs::read(path)?;
    let bad = |why: &str| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("{}: {why}", path.display()),
        )
    };
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .ok_or_else(|| bad("no end_header"))?;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| bad("header is not text"))?;
    if !header.contains("format binary_little_endian 1.0") {
        return Err(bad("only binary little-endian PLY is read here"));
    }
    let (mut vertices, mut faces, mut element) = (0usize, 0usize, "");
    let mut properties: Vec<(String, usize)> = Vec::new();
    for line in header.lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["element", "vertex", n] => {
                vertices = n.parse().map_err(|_| bad("bad vertex count"))?;
                element = "vertex";
            }
            ["element", "face", n] => {
                faces = n.parse().map_err(|_| bad("bad face count"))?;
                element = "face";
            }
            ["element", ..] => return Err(bad("elements other than vertex and face")),
            ["property", "list", count, index, _]
                if element == "face"
                    && (*count != "uchar" || !matches!(*index, "int" | "uint")) =>
            {
                return Err(bad("faces must be `list uchar int`"));
            }
            ["property", kind, name] if element == "vertex" => {
                let width = match *kind {
                    "float" | "int" | "uint" => 4,
                    "double" => 8,
                    "uchar" | "char" => 1,
                    "short" | "ushort" => 2,
                    _ => return Err(bad("unknown vertex property type")),
                };
                properties.push((format!("{kind} {name}"), width));
            }
            _ => {}
        }
    }
    let xyz: Vec<&str> = properties.iter().take(3).map(|(p, _)| p.as_str()).collect();
    let double = match xyz.as_slice() {
        ["float x", "float y", "float z"] => false,
        ["double x", "double y", "double z"] => true,
        _ => {
            return Err(bad(
                "vertex properties must start with x, y, z as float or double",
            ));
        }
    };
    let stride: usize = properties.iter().map(|(_, w)| w).sum();
    let mut at = end + 11;
    let mut points = Vec::with_capacity(vertices);
    for _ in 0..vertices {
        let record = bytes
            .get(at..at + stride)
            .ok_or_else(|| bad("truncated vertices"))?;
        let c = |k: usize| {
            if double {
                f64::from_le_bytes(record[8 * k..8 * k + 8].try_into().unwrap_or([0; 8]))
            } else {
                f64::from(f32::from_le_bytes(
                    record[4 * k..4 * k + 4].try_into().unwrap_or([0; 4]),
                ))
            }
        };
        points.push(Point3::new(c(0), c(1), c(2)));
        at += stride;
    }
    let mut triangles = Vec::with_capacity(faces);
    for _ in 0..faces {
        let record = bytes
            .get(at..at + 13)
            .ok_or_else(|| bad("truncated faces"))?;
        if record[0] != 3 {
            return Err(bad("a face is not a triangle"));
        }
        let i = |k: usize| {
            u32::from_le_bytes(record[1 + 4 * k..5 + 4 * k].try_into().unwrap_or([0; 4]))
        };
        let f = [i(0), i(1), i(2)];
        if f.iter().any(|&v| v as usize >= points.len()) {
            return Err(bad("a face indexes past the vertices"));
        }
        triangles.push(f);
        at += 13;
    }
    Ok(Surface {
        vertices: points,
        faces: triangles,
    })
}

/// Reads the cutter positions of a robot log (`kerf-sim robot --log`): the TCP position
/// (`x_mm,y_mm,z_mm`) and its z axis (`zx,zy,zz`, out of the tool), found by the header's names;
/// the cutter's axis points back up the tool.
pub fn read_trajectory(path: &Path) -> io::Result<Vec<CutterPose>> {
    let text = std::fs::read_to_string(path)?;
    let bad = |line: usize, why: &str| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("{}:{line}: {why}", path.display()),
        )
    };
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| bad(1, "empty file"))?
        .split(',')
        .collect();
    let column = |name: &str| {
        header.iter().position(|h| h.trim() == name).ok_or_else(|| {
            bad(
                1,
                &format!("no `{name}` column (is this a kerf-sim robot log?)"),
            )
        })
    };
    let columns = ["x_mm", "y_mm", "z_mm", "zx", "zy", "zz"]
        .map(column)
        .into_iter()
        .collect::<io::Result<Vec<usize>>>()?;
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(k, line)| {
            let fields: Vec<&str> = line.split(',').collect();
            let v = columns
                .iter()
                .map(|&c| {
                    fields
                        .get(c)
                        .and_then(|f| f.trim().parse::<f64>().ok())
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| bad(k + 2, "a position or axis is missing or not a number"))
                })
                .collect::<io::Result<Vec<f64>>>()?;
            let axis = -Vector3::new(v[3], v[4], v[5])
                .try_normalize(1e-9)
                .ok_or_else(|| bad(k + 2, "the tool axis is zero"))?;
            Ok(CutterPose {
                tip: Point3::new(v[0], v[1], v[2]),
                axis,
            })
        })
        .collect()
}

/// The coordinate frame a plan's points are in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlanFrame {
    /// The robot base (a plan made with the implant's fiducial touches).
    Base,
    /// The implant's own (CT) frame.
    Implant,
}

/// A plan file (`kerf plan`'s `plan.json`) as the cut simulator reads it.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedCut {
    /// The frame of [`PlannedCut::stretches`].
    pub frame: PlanFrame,
    /// The plan's cutter radius, mm.
    pub cutter_radius_mm: f64,
    /// The plan's points in order, in stretches (a point flagged `TRANSFER` starts the next),
    /// each axis from the tip toward the spindle as the plan has it.
    pub stretches: Vec<Vec<CutterPose>>,
    /// The safe plane: unit normal and height, mm (`normal . x = height`).
    pub safe_plane: (Vector3<f64>, f64),
    /// The direction the implant goes in along (unit, out of the head), when the plan states it.
    pub insertion: Option<Vector3<f64>>,
}

/// The point flag that starts a new stretch (kerf-link's `PointFlags::TRANSFER`).
const TRANSFER_FLAG: &str = "TRANSFER";

/// A plan file's point, as the plan file writes it.
#[derive(serde::Deserialize)]
struct PlanPoint {
    position_mm: [f64; 3],
    axis: [f64; 3],
    flags: Vec<String>,
}

/// The cutter's way from `from` to `to` over the plane `(normal, height)`: up `from`'s axis to
/// the plane, then to the point above `to` on its axis (the moves in between are straight).
pub fn over_plane(
    from: &CutterPose,
    to: &CutterPose,
    (normal, height): (Vector3<f64>, f64),
) -> [CutterPose; 2] {
    let up = |p: &CutterPose| CutterPose {
        tip: p.tip + p.axis * ((height - normal.dot(&p.tip.coords)) / normal.dot(&p.axis)).max(0.0),
        axis: p.axis,
    };
    [up(from), up(to)]
}

/// The cutter's positions as the appliance moves through stretches in order (each with the safe
/// plane of its plan): joined by the transfers over the destination's plane.
pub fn join_over_planes<'a>(
    stretches: impl IntoIterator<Item = (&'a [CutterPose], (Vector3<f64>, f64))>,
) -> Vec<CutterPose> {
    let mut motion: Vec<CutterPose> = Vec::new();
    for (stretch, plane) in stretches {
        if let (Some(from), Some(to)) = (motion.last(), stretch.first()) {
            let hop = over_plane(from, to, plane);
            motion.extend(hop);
        }
        motion.extend_from_slice(stretch);
    }
    motion
}

/// Reads a plan file (`{"format": "kerf-plan-3", "frame", "units": "Millimetre", "parameters":
/// {"cutter_radius_mm", ...}, "points": [{"position_mm": [x, y, z], "axis": [ax, ay, az],
/// "flags": [name, ...]}, ...]}`), or the `plan.json` in a directory.
pub fn read_plan(path: &Path) -> io::Result<PlannedCut> {
    let file = if path.is_dir() {
        path.join("plan.json")
    } else {
        path.to_path_buf()
    };
    let bad = |why: String| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("{}: {why}", file.display()),
        )
    };
    let value: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&file)?).map_err(|e| bad(e.to_string()))?;
    if value["format"] != "kerf-plan-3" {
        return Err(bad(format!(
            "format {}, not a kerf-plan-3 plan file",
            value["format"]
        )));
    }
    if value["units"] != "Millimetre" {
        return Err(bad(format!(
            "units {}; plans are in millimetres",
            value["units"]
        )));
    }
    let frame = match value["frame"].as_str() {
        Some("Base") => PlanFrame::Base,
        Some("Implant") => PlanFrame::Implant,
        _ => {
            return Err(bad(format!(
                "frame {}, not Base or Implant",
                value["frame"]
            )));
        }
    };
    let cutter_radius_mm = value["parameters"]["cutter_radius_mm"]
        .as_f64()
        .filter(|r| r.is_finite() && *r > 0.0)
        .ok_or_else(|| bad("no positive `parameters.cutter_radius_mm`".into()))?;
    let points: Vec<PlanPoint> = serde_json::from_value(value["points"].clone()).map_err(|e| {
        bad(format!(
            "`points` is not a list of {{position_mm, axis, flags}}: {e}"
        ))
    })?;
    if points.is_empty() {
        return Err(bad("no points".into()));
    }
    let mut stretches: Vec<Vec<CutterPose>> = Vec::new();
    for (i, q) in points.iter().enumerate() {
        let axis = Vector3::from(q.axis);
        let finite = q.position_mm.iter().chain(&q.axis).all(|c| c.is_finite());
        if !finite || (axis.norm() - 1.0).abs() > 1e-3 {
            return Err(bad(format!(
                "point {i}: not finite, or its axis is not a unit vector"
            )));
        }
        let pose = CutterPose {
            tip: Point3::from(q.position_mm),
            axis: axis.normalize(),
        };
        let transfer = q.flags.iter().any(|f| f == TRANSFER_FLAG);
        match stretches.last_mut() {
            Some(stretch) if !transfer => stretch.push(pose),
            _ => stretches.push(vec![pose]),
        }
    }
    let plane = &value["parameters"]["safe_plane"];
    let safe_plane = serde_json::from_value::<[f64; 3]>(plane["normal"].clone())
        .ok()
        .and_then(|n| Vector3::from(n).try_normalize(1e-9))
        .zip(plane["height_mm"].as_f64())
        .filter(|(n, h)| n.iter().all(|c| c.is_finite()) && h.is_finite())
        .ok_or_else(|| {
            bad("no `parameters.safe_plane` with a `normal` and a `height_mm`".into())
        })?;
    let insertion = match &value["parameters"]["insertion_direction"] {
        serde_json::Value::Null => None,
        given => {
            let d: [f64; 3] = serde_json::from_value(given.clone())
                .map_err(|_| bad("`parameters.insertion_direction` is not [x, y, z]".into()))?;
            Some(
                Vector3::from(d)
                    .try_normalize(1e-9)
                    .filter(|v| v.iter().all(|c| c.is_finite()))
                    .ok_or_else(|| {
                        bad("`parameters.insertion_direction` is not a direction".into())
                    })?,
            )
        }
    };
    Ok(PlannedCut {
        frame,
        cutter_radius_mm,
        stretches,
        safe_plane,
        insertion,
    })
}

/// Writes points as CSV (`x_mm,y_mm,z_mm`, one per line).
pub fn write_points_csv(path: &Path, points: &[Point3<f64>]) -> io::Result<()> {
    let mut out = io::BufWriter::new(std::fs::File::create(path)?);
    writeln!(out, "x_mm,y_mm,z_mm")?;
    for p in points {
        writeln!(out, "{:.6},{:.6},{:.6}", p.x, p.y, p.z)?;
    }
    out.flush()
}

/// Reads points written by [`write_points_csv`].
pub fn read_points_csv(path: &Path) -> io::Result<Vec<Point3<f64>>> {
    let text = std::fs::read_to_string(path)?;
    text.lines()
        .enumerate()
        .skip(1)
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(k, line)| {
            let v: Vec<f64> = line
                .split(',')
                .map(|f| f.trim().parse::<f64>())
                .collect::<Result<_, _>>()
                .map_err(|_| {
                    io::Error::new(
                        io::ErrorKind::InvalidData,
                        format!("{}:{}: not three numbers", path.display(), k + 1),
                    )
                })?;
            match v.as_slice() {
                [x, y, z] => Ok(Point3::new(*x, *y, *z)),
                _ => Err(io::Error::new(
                    io::ErrorKind::InvalidData,
                    format!("{}:{}: not three numbers", path.display(), k + 1),
                )),
            }
        })
        .collect()
}

/// A rigid transform as a row-major 4x4 matrix.
pub fn matrix(t: &Isometry3<f64>) -> [[f64; 4]; 4] {
    let m = t.to_homogeneous();
    let mut rows = [[0.0; 4]; 4];
    for (r, row) in rows.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[(r, c)];
        }
    }
    rows
}

/// Points as `[x, y, z]` arrays.
pub fn points(p: &[Point3<f64>]) -> Vec<[f64; 3]> {
    p.iter().map(|q| [q.x, q.y, q.z]).collect()
}

/// Writes `value` as pretty JSON.
pub fn write_json(path: &Path, value: &impl Serialize) -> io::Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(io::Error::other)?;
    std::fs::write(path, text + "\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_ply_reads_back_and_a_truncated_one_is_refused() {
        let dir = std::env::temp_dir().join(format!("kerf-sim-ply-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("t.ply");
        let vertices = vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.5, 0.0, 0.0),
            Point3::new(0.0, 2.25, -1.0),
        ];
        write_ply(&path, &vertices, &[[0, 1, 2]]).expect("write");
        let s = read_ply(&path).expect("read");
        assert_eq!(s.vertices, vertices);
        assert_eq!(s.faces, vec![[0, 1, 2]]);
        let bytes = std::fs::read(&path).expect("read bytes");
        std::fs::write(&path, &bytes[..bytes.len() - 4]).expect("truncate");
        let e = read_ply(&path).expect_err("truncated");
        assert!(e.to_string().contains("truncated faces"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
