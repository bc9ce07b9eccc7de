//! The report's interactive 3D view: the plan's scene as JSON for the viewer that
//! `host/review/` builds with three.js (`dist/viewer.js`, inlined: the page stays one file that
//! opens offline). Everything is in the CT frame, in mm, thinned for display.

use std::collections::{HashMap, HashSet};

use nalgebra::{Point3, Vector3};
use serde_json::{Value, json};

use crate::report_view::{View, gap_scale, quantile, thinned};

/// The viewer, bundled with three.js (MIT, `host/review/LICENSE-three.txt`).
const VIEWER: &str = include_str!("../review/dist/viewer.js");

/// Scan points shown at most.
pub(crate) const SCAN_POINTS: usize = 30_000;
/// CT points shown at most.
const CT_POINTS: usize = 20_000;
/// How far beyond the contour the view shows the CT, mm.
pub const CT_AROUND_MM: f64 = 25.0;
/// Cell of the grid the implant's vertices are clustered on for display, mm: a see-through
/// display of its shape, not a model.
const IMPLANT_CELL_MM: f64 = 1.0;
/// Every how many toolpath points a tool axis is drawn.
const AXIS_EVERY: usize = 25;
/// Length of a drawn tool axis, mm.
const AXIS_MM: f64 = 8.0;

/// What the 3D view shows, CT frame, mm. A refused plan has no toolpath and no predicted gaps,
/// and before the contour was found no contour either.
#[derive(Clone, Copy)]
pub struct Scene<'a> {
    /// Registered scan points.
    pub scan: &'a [Point3<f64>],
    /// Mean curvature per scan point, 1/mm.
    pub scan_curvature: &'a [f64],
    /// Distance of each scan point to the CT surface, mm.
    pub scan_residual: &'a [f64],
    /// The CT's vertices (those within [`CT_AROUND_MM`] of the contour are shown).
    pub ct: &'a [Point3<f64>],
    /// The contour's stations.
    pub contour: &'a [Point3<f64>],
    /// Predicted gap at each station (empty: not predicted), mm.
    pub contour_gap_mm: &'a [f64],
    /// Whether each station lies in a relief (empty: none known).
    pub contour_relief: &'a [bool],
    /// Toolpath points and tool axes.
    pub toolpath: &'a [(Point3<f64>, Vector3<f64>)],
    /// The implant's vertices and triangles.
    pub implant: (&'a [Point3<f64>], &'a [[u32; 3]]),
    /// Measured gap along the true edge at the top face (empty before a cut), mm.
    pub gaps_top: &'a [(Point3<f64>, f64)],
}

impl Scene<'_> {
    /// The points the views frame: the contour, or the scan before a contour was found (a plane
    /// needs three points).
    pub(crate) fn framed(&self) -> &[Point3<f64>] {
        if self.contour.len() >= 3 {
            self.contour
        } else {
            self.scan
        }
    }
}

/// Coordinates to 0.01 mm: finer than the display shows, and short in the page.
fn flat<'p>(points: impl Iterator<Item = &'p Point3<f64>>) -> Vec<f32> {
    points
        .flat_map(|p| [p.x, p.y, p.z].map(|c| ((c * 100.0).round() / 100.0) as f32))
        .collect()
}

fn field(quantity: &str, unit: &str, map: &str, values: Vec<f64>, scale: f64) -> Value {
    let range = if map == "diverging" {
        [-scale, scale]
    } else {
        [0.0, scale]
    };
    json!({
        "quantity": quantity,
        "unit": unit,
        "map": map,
        "range": range,
        // Four significant digits.
        "values": values.iter().map(|v| format!("{v:.4e}").parse::<f32>().unwrap_or(0.0)).collect::<Vec<f32>>(),
    })
}

/// The mesh decimated by vertex clustering: the vertices in each `cell_mm` cube merged into
/// their mean, each triangle between three different clusters kept once (in the mesh's order,
/// so the same mesh gives the same display).
fn clustered(
    vertices: &[Point3<f64>],
    faces: &[[u32; 3]],
    cell_mm: f64,
) -> (Vec<Point3<f64>>, Vec<u32>) {
    let mut cluster_of_cell: HashMap<[i64; 3], u32> = HashMap::new();
    let mut sums: Vec<(Vector3<f64>, f64)> = Vec::new();
    let cluster: Vec<u32> = vertices
        .iter()
        .map(|p| {
            let cell = [p.x, p.y, p.z].map(|c| (c / cell_mm).floor() as i64);
            let next = sums.len() as u32;
            let k = *cluster_of_cell.entry(cell).or_insert(next);
            if k == next {
                sums.push((Vector3::zeros(), 0.0));
            }
            sums[k as usize].0 += p.coords;
            sums[k as usize].1 += 1.0;
            k
        })
        .collect();
    let mut seen = HashSet::new();
    let indices = faces
        .iter()
        .filter_map(|f| {
            let [a, b, c] = f.map(|v| cluster.get(v as usize).copied());
            let (a, b, c) = (a?, b?, c?);
            let mut key = [a, b, c];
            key.sort_unstable();
            (a != b && b != c && a != c && seen.insert(key)).then_some([a, b, c])
        })
        .flatten()
        .collect();
    let points = sums.iter().map(|(sum, n)| Point3::from(sum / *n)).collect();
    (points, indices)
}

/// The scene as the viewer reads it.
fn scene_json(s: &Scene<'_>) -> Value {
    let framed = s.framed();
    let n = framed.len().max(1) as f64;
    let centre = Point3::from(framed.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n);
    let radius = framed
        .iter()
        .map(|p| (p - centre).norm())
        .fold(1.0, f64::max);
    // Looking down the toolpath's mean axis (the tool's side of the implant), +y up the screen;
    // without a toolpath, along the framed points' plane normal from outside the skull.
    let axis_sum: Vector3<f64> = s.toolpath.iter().map(|(_, a)| *a).sum();
    let outside = || {
        let normal = View::of(framed).normal();
        let skull = s.ct.iter().map(|p| p.coords).sum::<Vector3<f64>>() / s.ct.len().max(1) as f64;
        if normal.dot(&(centre.coords - skull)) < 0.0 {
            -normal
        } else {
            normal
        }
    };
    let down_axis = axis_sum.try_normalize(1e-9).unwrap_or_else(outside);
    let side: Vector3<f64> = if down_axis.y.abs() < 0.9 {
        Vector3::y()
    } else {
        Vector3::x()
    };
    // 35° off the axis, toward `side`: the walls and the tool's lean show.
    let across = (side - down_axis * side.dot(&down_axis)).normalize();
    let tilt = 35f64.to_radians();
    let view = down_axis * tilt.cos() - across * tilt.sin();
    let up = down_axis * tilt.sin() + across * tilt.cos();
    let scan: Vec<usize> = thinned(s.scan.len(), SCAN_POINTS).collect();
    let values = |v: &[f64]| -> Vec<f64> {
        scan.iter()
            .map(|&i| v.get(i).copied().unwrap_or(0.0))
            .collect()
    };
    let curvature = values(s.scan_curvature);
    let residual = values(s.scan_residual);
    let curvature_scale =
        quantile(&curvature.iter().map(|h| h.abs()).collect::<Vec<_>>(), 0.95).max(1e-4);
    let residual_scale = quantile(&residual, 0.95).max(0.01);
    let scan_positions = flat(scan.iter().map(|&i| &s.scan[i]));
    let near: Vec<&Point3<f64>> =
        s.ct.iter()
            .filter(|p| (*p - centre).norm() < radius + CT_AROUND_MM)
            .collect();
    let ct = flat(thinned(near.len(), CT_POINTS).map(|i| near[i]));
    let tool: Vec<f32> = flat(s.toolpath.iter().map(|(p, _)| p));
    let axes: Vec<f32> = s
        .toolpath
        .iter()
        .step_by(AXIS_EVERY)
        .flat_map(|(p, a)| {
            let q = p + a * AXIS_MM;
            [p.x, p.y, p.z, q.x, q.y, q.z].map(|c| c as f32)
        })
        .collect();
    let (vertices, faces) = s.implant;
    let (implant, indices) = clustered(vertices, faces, IMPLANT_CELL_MM);
    let predicted_scale = gap_scale(s.contour_gap_mm.iter().copied());
    let mut layers = serde_json::Map::new();
    layers.insert(
        "scan".into(),
        json!({"kind": "points", "positions": scan_positions, "size_mm": 0.5,
               "field": field("scan: mean curvature", "1/mm", "diverging", curvature, curvature_scale)}),
    );
    layers.insert(
        "residual".into(),
        json!({"kind": "points", "positions_of": "scan", "size_mm": 0.5, "hidden": true,
               "field": field("scan: registration residual", "mm", "sequential", residual, residual_scale)}),
    );
    layers.insert(
        "ct".into(),
        json!({"kind": "points", "positions": ct, "size_mm": 0.4, "colour": 0.55}),
    );
    if !s.contour.is_empty() {
        layers.insert(
            "contour".into(),
            json!({"kind": "line", "positions": flat(s.contour.iter()), "colour_hex": 0xff3030}),
        );
    }
    if !s.toolpath.is_empty() {
        layers.insert(
            "toolpath".into(),
            json!({"kind": "line", "closed": false, "positions": tool, "colour_hex": 0x30d0ff}),
        );
        layers.insert(
            "axes".into(),
            json!({"kind": "segments", "positions": axes, "colour_hex": 0xffd040}),
        );
    }
    if !faces.is_empty() {
        layers.insert(
            "implant".into(),
            json!({"kind": "mesh", "positions": flat(implant.iter()), "indices": indices,
                   "colour_hex": 0xd8c8a0}),
        );
    }
    if !s.gaps_top.is_empty() {
        let top_scale = gap_scale(s.gaps_top.iter().map(|g| g.1));
        layers.insert(
            "gap".into(),
            json!({"kind": "points", "positions": flat(s.gaps_top.iter().map(|(p, _)| p)), "size_mm": 1.2,
                   "field": field("cut edge: measured gap (blue: too large)", "mm", "diverging",
                                  s.gaps_top.iter().map(|g| g.1).collect(), top_scale)}),
        );
    }
    json!({
        "frame": "CT",
        "units": "mm",
        "centre": [centre.x, centre.y, centre.z],
        "radius_mm": radius,
        "view_direction": [view.x, view.y, view.z],
        "view_up": [up.x, up.y, up.z],
        "layers": layers,
        "stations": {
            "positions": flat(s.contour.iter()),
            "gap_mm": s.contour_gap_mm.iter().map(|g| *g as f32).collect::<Vec<f32>>(),
            "relief": s.contour_relief,
            "range": [-predicted_scale, predicted_scale],
            "field": field("contour: predicted gap", "mm", "diverging", s.contour_gap_mm.to_vec(), predicted_scale),
        },
    })
}

/// The 3D view's section of the page: the layer switches, the canvas, the colour bar, the
/// picked station, the scene and the viewer.
pub fn section(s: &Scene<'_>) -> String {
    let scene = scene_json(s);
    let mut boxes = String::new();
    if let Some(layers) = scene["layers"].as_object() {
        for (name, layer) in layers {
            let checked = if layer["hidden"].as_bool() == Some(true) {
                ""
            } else {
                " checked"
            };
            boxes += &format!(
                "<label><input type=\"checkbox\" data-layer=\"{name}\"{checked}> {name}</label> "
            );
        }
    }
    format!(
        "<h2>The plan in 3D</h2>\n<div id=\"kerf-3d\" style=\"max-width:1100px\">\
         <div class=\"kerf-layers\">{boxes}</div>\
         <div class=\"kerf-canvas\"></div>\
         <div><canvas class=\"kerf-bar\" width=\"300\" height=\"14\"></canvas> \
         <span class=\"kerf-bar-label\"></span></div>\
         <p class=\"kerf-pick\">Drag to orbit, scroll to zoom, click a contour station to see it.</p>\
         </div>\n<script type=\"application/json\" id=\"kerf-scene\">{scene}</script>\n\
         <script>{VIEWER}</script>\n"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scene_is_json_with_every_layer_and_the_viewer_inline() {
        let ring: Vec<Point3<f64>> = (0..200)
            .map(|i| {
                let t = std::f64::consts::TAU * f64::from(i) / 200.0;
                Point3::new(20.0 * t.cos() + 0.004, 20.0 * t.sin(), 5.0)
            })
            .collect();
        let values: Vec<f64> = (0..200).map(|i| f64::from(i) * 1e-3 - 0.1).collect();
        let tool: Vec<(Point3<f64>, Vector3<f64>)> =
            ring.iter().map(|p| (*p, Vector3::z())).collect();
        let relief: Vec<bool> = (0..200).map(|i| i == 7).collect();
        let gaps: Vec<(Point3<f64>, f64)> = ring.iter().map(|p| (*p, 0.2)).collect();
        let faces = [[0u32, 1, 2], [2, 3, 4]];
        let scene = Scene {
            scan: &ring,
            scan_curvature: &values,
            scan_residual: &values,
            ct: &ring,
            contour: &ring,
            contour_gap_mm: &values,
            contour_relief: &relief,
            toolpath: &tool,
            implant: (&ring, &faces),
            gaps_top: &gaps,
        };
        let page = section(&scene);
        let start = page.find("id=\"kerf-scene\">").map(|i| i + 16).unwrap();
        let end = page[start..].find("</script>").unwrap() + start;
        let json: Value = serde_json::from_str(&page[start..end]).unwrap();
        let layers = json["layers"].as_object().unwrap();
        for name in [
            "scan", "residual", "ct", "contour", "toolpath", "axes", "implant", "gap",
        ] {
            assert!(layers.contains_key(name), "{name}");
            assert!(page.contains(&format!("data-layer=\"{name}\"")), "{name}");
        }
        // Coordinates to 0.01 mm; every station with its gap and relief.
        assert_eq!(json["layers"]["scan"]["positions"][0].as_f64(), Some(20.0));
        assert_eq!(json["stations"]["gap_mm"].as_array().unwrap().len(), 200);
        assert_eq!(json["stations"]["relief"][7], true);
        assert_eq!(
            json["layers"]["axes"]["positions"]
                .as_array()
                .unwrap()
                .len(),
            8 * 6
        );
        assert_eq!(json["layers"]["scan"]["field"]["unit"], "1/mm");
        // The viewer inline, with three.js's licence header.
        assert!(page.contains(VIEWER) && VIEWER.contains("Three.js Authors"));
    }

    #[test]
    fn the_implant_is_decimated_by_clustering_and_keeps_its_extent() {
        // A 10 mm square of 0.1 mm triangles: 10,201 vertices, 20,000 triangles.
        let square = crate::mesh::plate(100, 0.1);
        let (points, indices) = clustered(&square.vertices, &square.faces, 1.0);
        // One cluster per 1 mm cell (the far edge's row of vertices in cells of their own).
        assert_eq!(points.len(), 11 * 11);
        assert!(
            indices.len() % 3 == 0 && indices.len() / 3 >= 150,
            "{}",
            indices.len() / 3
        );
        assert!(indices.iter().all(|&k| (k as usize) < points.len()));
        let reach = points.iter().map(|p| p.x.max(p.y)).fold(0.0, f64::max);
        assert!(reach > 9.5, "the extent is kept: {reach}");
    }
}
