//! The `kerf` subcommands: each parses nothing itself (clap did), calls the library, prints.

pub mod calibrate;
pub mod demo;
pub mod demo_files;
pub mod evaluate;
pub mod link;
pub mod plan;
pub mod register;
pub mod review;

use std::path::Path;
use std::process::ExitCode;

use kerf_host::registration::initial_pose::PoseError;

/// How a command failed, and the exit code that says so.
#[derive(Debug)]
pub enum Failure {
    /// Bad input: a file that cannot be read or makes no sense (exit 1).
    Input(String),
    /// The computation refused to give a result (exit 3): e.g. a registration that did not
    /// converge, or the appliance refused a plan or a command.
    Refused(String),
    /// The kerf link failed: it could not be opened, dropped, or went unanswered (exit 4).
    Link(String),
}

impl Failure {
    /// Prints the message and returns the exit code.
    pub fn report(self) -> ExitCode {
        match self {
            Failure::Input(m) => {
                eprintln!("error: {m}");
                ExitCode::from(1)
            }
            Failure::Refused(m) => {
                eprintln!("refused: {m}");
                ExitCode::from(3)
            }
            Failure::Link(m) => {
                eprintln!("link: {m}");
                ExitCode::from(4)
            }
        }
    }
}

impl From<PoseError> for Failure {
    fn from(e: PoseError) -> Self {
        match e {
            PoseError::Input(m) => Failure::Input(m),
            PoseError::Refused(m) => Failure::Refused(m),
        }
    }
}

/// The values of the named columns of a CSV file with a header row, one row per line, each
/// finite; an error naming the file, the line and the column otherwise.
pub fn read_csv_columns(path: &Path, names: &[&str]) -> Result<Vec<Vec<f64>>, Failure> {
    let at = |what: String| Failure::Input(format!("{}: {what}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| at(e.to_string()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .map(str::trim)
        .collect();
    let columns = names
        .iter()
        .map(|name| {
            header
                .iter()
                .position(|h| h == name)
                .ok_or_else(|| at(format!("no `{name}` column ({} needed)", names.join(", "))))
        })
        .collect::<Result<Vec<usize>, Failure>>()?;
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, line)| {
            let v: Vec<&str> = line.split(',').map(str::trim).collect();
            columns
                .iter()
                .map(|&k| {
                    v.get(k)
                        .and_then(|s| s.parse::<f64>().ok())
                        .filter(|f| f.is_finite())
                        .ok_or_else(|| {
                            at(format!("line {}: not a finite number in column {k}", i + 2))
                        })
                })
                .collect()
        })
        .collect()
}

/// A measured edge of a cut implant, in order along it: CSV with `x_mm,y_mm,z_mm` columns, or a
/// PLY of points; at least three.
pub fn read_edge(path: &Path) -> Result<Vec<nalgebra::Point3<f64>>, Failure> {
    let edge: Vec<nalgebra::Point3<f64>> = if path.extension().is_some_and(|e| e == "csv") {
        read_csv_columns(path, &["x_mm", "y_mm", "z_mm"])?
            .iter()
            .map(|v| nalgebra::Point3::new(v[0], v[1], v[2]))
            .collect()
    } else {
        let options = kerf_host::mesh::io::LoadOptions {
            units: kerf_host::mesh::io::Units::Mm,
            require_faces: false,
        };
        kerf_host::mesh::io::load(path, options)
            .map_err(|e| Failure::Input(e.to_string()))?
            .vertices
    };
    if edge.len() < 3 {
        return Err(Failure::Input(format!(
            "{}: {} edge points; a closed edge needs at least three",
            path.display(),
            edge.len()
        )));
    }
    Ok(edge)
}
