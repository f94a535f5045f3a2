//! Bake: one texture atlas for the mesh, for the offline manual and for sending the model.
//! Each triangle takes one view (large projected area, visible in its depth map), smoothed
//! so that neighbours agree (Potts, iterated conditional modes, as in Lempitsky & Ivanov
//! 2007 with a simpler solver); connected triangles of one view form a chart whose texture
//! is the crop of that view around it; the crops are packed on shelves. Along a seam between
//! charts both sides blend in the other side's view, half and half at the seam itself, so the
//! texture is continuous there.
use std::collections::{BTreeMap, VecDeque};

use remar_core::{
    mesh::{Mesh, TexturedMesh},
    nalgebra::{Point2, Point3, Vector3},
    PluginError, RgbImage,
};

use crate::{
    options::Options,
    scene::{Scene, View},
};

/// Grey for triangles no view sees.
const UNSEEN: [u8; 3] = [128, 128, 128];

struct Face {
    corners: [Point3<f64>; 3],
    centroid: Point3<f64>,
    normal: Vector3<f64>,
}

/// Where a chart's crop lies in its view and in the atlas.
struct Chart {
    view: usize,
    faces: Vec<usize>,
    /// Crop origin in the view's pixels and size in atlas texels.
    origin: [i64; 2],
    size: [usize; 2],
    atlas: [usize; 2],
}

fn faces(scene: &Scene) -> Vec<Face> {
    scene
        .triangles
        .iter()
        .map(|t| {
            let corners = t.map(|i| Point3::from(scene.positions[i as usize].map(f64::from)));
            let normal = (corners[1] - corners[0]).cross(&(corners[2] - corners[0]));
            let centroid =
                Point3::from((corners[0].coords + corners[1].coords + corners[2].coords) / 3.0);
            Face {
                corners,
                centroid,
                normal,
            }
        })
        .collect()
}

/// Whether the view's depth map agrees that it sees `point`.
fn sees(view: &View, point: &Point3<f64>, tolerance: f64) -> bool {
    let q = view.projection * point.to_homogeneous();
    if q.z <= 0.0 {
        return false;
    }
    let (x, y) = (q.x / q.z, q.y / q.z);
    if x < -0.5 || y < -0.5 {
        return false;
    }
    match view.depth.get((x + 0.5) as u32, (y + 0.5) as u32) {
        Some(&d) if d > 0.0 => (q.z - f64::from(d)).abs() <= tolerance * f64::from(d),
        _ => false,
    }
}

fn project(view: &View, point: &Point3<f64>) -> Option<Point2<f64>> {
    view.camera
        .project(&(view.camera_from_world * point).coords)
        .filter(|p| view.camera.contains(p))
}

/// A face's corners in a view's image, where all three fall inside it.
fn projected_corners(view: &View, face: &Face) -> Option<Vec<Point2<f64>>> {
    face.corners.iter().map(|c| project(view, c)).collect()
}

/// The views that see a face whole, with the face's area in each (pixels²).
fn data_terms(scene: &Scene, face: &Face, tolerance: f64) -> Vec<(usize, f64)> {
    let mut out = Vec::new();
    for (index, view) in scene.views.iter().enumerate() {
        let towards: Vector3<f64> = view.centre - face.centroid;
        if face.normal.norm() <= 0.0
            || face.normal.dot(&towards).abs() < 0.1 * face.normal.norm() * towards.norm()
        {
            continue;
        }
        let inward = face.corners.map(|c| c + (face.centroid - c) * 0.1);
        if !sees(view, &face.centroid, tolerance)
            || !inward.iter().all(|p| sees(view, p, tolerance))
        {
            continue;
        }
        let Some(pixels) = projected_corners(view, face) else {
            continue;
        };
        let area = ((pixels[1] - pixels[0]).perp(&(pixels[2] - pixels[0])) / 2.0).abs();
        if area > 0.0 {
            out.push((index, area));
        }
    }
    out
}

/// Faces sharing an edge, per face.
fn adjacency(triangles: &[[u32; 3]]) -> Vec<Vec<usize>> {
    let mut edges: BTreeMap<(u32, u32), Vec<usize>> = BTreeMap::new();
    for (f, t) in triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            edges.entry((a.min(b), a.max(b))).or_default().push(f);
        }
    }
    let mut neighbours = vec![Vec::new(); triangles.len()];
    for faces in edges.values() {
        for &f in faces {
            for &g in faces {
                if f != g && !neighbours[f].contains(&g) {
                    neighbours[f].push(g);
                }
            }
        }
    }
    neighbours
}

/// One view per face: the largest projected area, then a few sweeps of iterated conditional
/// modes on `1 − area/best + λ · (neighbours with another view)`.
fn choose_views(
    data: &[Vec<(usize, f64)>],
    neighbours: &[Vec<usize>],
    smoothness: f64,
) -> Vec<Option<usize>> {
    let mut labels: Vec<Option<usize>> = data
        .iter()
        .map(|d| {
            d.iter()
                .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
                .map(|(v, _)| *v)
        })
        .collect();
    for _ in 0..4 {
        let mut changed = false;
        for f in 0..data.len() {
            let Some(best) = data[f].iter().map(|d| d.1).max_by(f64::total_cmp) else {
                continue;
            };
            let cost = |view: usize, area: f64| {
                let disagreeing = neighbours[f]
                    .iter()
                    .filter(|&&g| labels[g].is_some_and(|l| l != view))
                    .count();
                1.0 - area / best + smoothness * disagreeing as f64
            };
            let choice = data[f]
                .iter()
                .map(|&(v, a)| (v, cost(v, a)))
                .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)))
                .map(|(v, _)| v);
            if choice != labels[f] {
                labels[f] = choice;
                changed = true;
            }
        }
        if !changed {
            break;
        }
    }
    labels
}

/// Connected faces of one view.
fn charts(labels: &[Option<usize>], neighbours: &[Vec<usize>]) -> Vec<(usize, Vec<usize>)> {
    let mut seen = vec![false; labels.len()];
    let mut out = Vec::new();
    for start in 0..labels.len() {
        let Some(view) = labels[start] else { continue };
        if seen[start] {
            continue;
        }
        seen[start] = true;
        let mut queue = VecDeque::from([start]);
        let mut members = Vec::new();
        while let Some(f) = queue.pop_front() {
            members.push(f);
            for &g in &neighbours[f] {
                if !seen[g] && labels[g] == Some(view) {
                    seen[g] = true;
                    queue.push_back(g);
                }
            }
        }
        out.push((view, members));
    }
    out
}

/// Places rectangles on shelves, tallest first; returns the atlas size.
fn pack(charts: &mut [Chart], reserved: [usize; 2]) -> [usize; 2] {
    let total: usize = charts
        .iter()
        .map(|c| (c.size[0] + 1) * (c.size[1] + 1))
        .sum();
    let widest = charts.iter().map(|c| c.size[0] + 1).max().unwrap_or(1);
    let width = widest
        .max((total as f64).sqrt().ceil() as usize)
        .max(reserved[0] + 1);
    let mut order: Vec<usize> = (0..charts.len()).collect();
    order.sort_by(|&a, &b| charts[b].size[1].cmp(&charts[a].size[1]).then(a.cmp(&b)));
    // The reserved corner (the grey patch for unseen faces) opens the first shelf.
    let (mut x, mut y, mut shelf) = (reserved[0] + 1, 0, reserved[1] + 1);
    for i in order {
        let [w, h] = charts[i].size;
        if x + w > width {
            x = 0;
            y += shelf;
            shelf = 0;
        }
        charts[i].atlas = [x, y];
        x += w + 1;
        shelf = shelf.max(h + 1);
    }
    [width, y + shelf]
}

/// The surface point a view pixel shows on a face's plane.
fn on_plane(
    view: &View,
    face: &Face,
    pixel: &Point2<f64>,
    world_from_camera: &remar_core::nalgebra::Isometry3<f64>,
) -> Option<Point3<f64>> {
    let ray = view.camera.unproject(pixel)?;
    let direction = world_from_camera.rotation * ray;
    let origin = view.centre;
    let denominator = face.normal.dot(&direction);
    if denominator.abs() < 1e-12 {
        return None;
    }
    let t = face.normal.dot(&(face.corners[0] - origin)) / denominator;
    (t > 0.0).then(|| origin + direction * t)
}

fn distance_to_segment(p: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm()
}

/// Bakes the scene's mesh and views into one textured mesh.
pub fn bake(scene: &Scene, options: &Options) -> Result<TexturedMesh, PluginError> {
    let faces = faces(scene);
    let data: Vec<Vec<(usize, f64)>> = {
        use rayon::prelude::*;
        faces
            .par_iter()
            .map(|f| data_terms(scene, f, options.visibility_tolerance))
            .collect()
    };
    let neighbours = adjacency(&scene.triangles);
    let labels = choose_views(&data, &neighbours, options.bake_smoothness);
    let groups = charts(&labels, &neighbours);
    let pad = options.bake_padding_px as i64;
    // Texels per view pixel: 1 unless the crops would not fit the largest atlas side.
    let crop_of = |view: usize, members: &[usize]| {
        let v = &scene.views[view];
        let (mut low, mut high) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for &f in members {
            for c in &faces[f].corners {
                if let Some(p) = project(v, c) {
                    low = [low[0].min(p.x), low[1].min(p.y)];
                    high = [high[0].max(p.x), high[1].max(p.y)];
                }
            }
        }
        let (w, h) = (i64::from(v.camera.width), i64::from(v.camera.height));
        let x0 = (low[0].floor() as i64 - pad).clamp(0, w - 1);
        let y0 = (low[1].floor() as i64 - pad).clamp(0, h - 1);
        let x1 = (high[0].ceil() as i64 + pad).clamp(0, w - 1);
        let y1 = (high[1].ceil() as i64 + pad).clamp(0, h - 1);
        ([x0, y0], [(x1 - x0 + 1) as usize, (y1 - y0 + 1) as usize])
    };
    let crops: Vec<([i64; 2], [usize; 2])> = groups.iter().map(|(v, m)| crop_of(*v, m)).collect();
    let area: f64 = crops.iter().map(|(_, s)| (s[0] * s[1]) as f64).sum();
    let limit = options.bake_max_atlas_px as f64;
    let scale = (limit / (area * 1.5).sqrt()).min(1.0);
    let mut charts: Vec<Chart> = groups
        .into_iter()
        .zip(crops)
        .map(|((view, faces), (origin, size))| Chart {
            view,
            faces,
            origin,
            size: size.map(|s| ((s as f64 * scale).ceil() as usize).max(1)),
            atlas: [0, 0],
        })
        .collect();
    const GREY_PATCH: usize = 2;
    let [width, height] = pack(&mut charts, [GREY_PATCH, GREY_PATCH]);
    if width > options.bake_max_atlas_px || height > options.bake_max_atlas_px {
        return Err(PluginError::internal(format!(
            "the texture atlas came out {width}×{height}, over bake_max_atlas_px = {}",
            options.bake_max_atlas_px
        )));
    }
    let mut texture = RgbImage::filled(width as u32, height as u32, UNSEEN);
    let level = (1.0 / scale).log2().max(0.0);
    let band = options.bake_seam_band_px;
    // The view pixel a texel of a chart shows.
    let view_pixel = |chart: &Chart, i: usize, j: usize| {
        Point2::new(
            chart.origin[0] as f64 + (i as f64 + 0.5) / scale - 0.5,
            chart.origin[1] as f64 + (j as f64 + 0.5) / scale - 0.5,
        )
    };
    for chart in &charts {
        let view = &scene.views[chart.view];
        let world_from_camera = view.camera_from_world.inverse();
        let mut patch = vec![[0f32; 3]; chart.size[0] * chart.size[1]];
        for j in 0..chart.size[1] {
            for i in 0..chart.size[0] {
                let p = view_pixel(chart, i, j);
                patch[j * chart.size[0] + i] = view.mip.sample(p.x, p.y, level);
            }
        }
        // Seams: texels near an edge this chart shares with another view's face.
        if band > 0.0 {
            for &f in &chart.faces {
                let t = scene.triangles[f];
                let seams: Vec<(usize, [Point2<f64>; 2])> = (0..3)
                    .filter_map(|k| {
                        let (a, b) = (t[k], t[(k + 1) % 3]);
                        let other = neighbours[f].iter().find(|&&g| {
                            let u = scene.triangles[g];
                            u.contains(&a) && u.contains(&b)
                        })?;
                        let other_view = labels[*other].filter(|&v| v != chart.view)?;
                        let pa = project(view, &faces[f].corners[k])?;
                        let pb = project(view, &faces[f].corners[(k + 1) % 3])?;
                        Some((other_view, [pa, pb]))
                    })
                    .collect();
                if seams.is_empty() {
                    continue;
                }
                let Some(corners) = projected_corners(view, &faces[f]) else {
                    continue;
                };
                let texel_range = |axis: usize| {
                    let (low, high) = corners
                        .iter()
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), c| {
                            (l.min(c[axis]), h.max(c[axis]))
                        });
                    let origin = chart.origin[axis] as f64;
                    let first = ((low - origin + 0.5) * scale - 0.5).floor().max(0.0) as usize;
                    let last = (((high - origin + 0.5) * scale - 0.5).ceil().max(0.0) as usize)
                        .min(chart.size[axis] - 1);
                    first..=last
                };
                for j in texel_range(1) {
                    for i in texel_range(0) {
                        let p = view_pixel(chart, i, j);
                        if !inside(&p, &corners) {
                            continue;
                        }
                        let Some((other, distance)) = seams
                            .iter()
                            .map(|(v, [a, b])| (*v, distance_to_segment(&p, a, b)))
                            .min_by(|a, b| a.1.total_cmp(&b.1))
                        else {
                            continue;
                        };
                        if distance >= band {
                            continue;
                        }
                        let Some(point) = on_plane(view, &faces[f], &p, &world_from_camera) else {
                            continue;
                        };
                        let neighbour = &scene.views[other];
                        let Some(q) = project(neighbour, &point) else {
                            continue;
                        };
                        if !sees(neighbour, &point, options.visibility_tolerance) {
                            continue;
                        }
                        let weight = 0.5 * (1.0 - distance / band) as f32;
                        let theirs = neighbour.mip.sample(q.x, q.y, level);
                        let texel = &mut patch[j * chart.size[0] + i];
                        for c in 0..3 {
                            texel[c] = texel[c] * (1.0 - weight) + theirs[c] * weight;
                        }
                    }
                }
            }
        }
        for j in 0..chart.size[1] {
            for i in 0..chart.size[0] {
                let rgb = patch[j * chart.size[0] + i].map(|v| v.round().clamp(0.0, 255.0) as u8);
                texture.set(
                    (chart.atlas[0] + i) as u32,
                    (chart.atlas[1] + j) as u32,
                    rgb,
                );
            }
        }
    }
    // The mesh: each chart's own copy of its vertices, with their place in the atlas.
    let (w, h) = (width as f64, height as f64);
    let mut positions: Vec<[f32; 3]> = Vec::new();
    let mut uvs: Vec<[f32; 2]> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::with_capacity(scene.triangles.len());
    for chart in &charts {
        let view = &scene.views[chart.view];
        let mut copies: BTreeMap<u32, u32> = BTreeMap::new();
        for &f in &chart.faces {
            let t = scene.triangles[f];
            let mut corner = [0u32; 3];
            for k in 0..3 {
                let original = t[k];
                corner[k] = *copies.entry(original).or_insert_with(|| {
                    let position = scene.positions[original as usize];
                    let pixel = project(view, &faces[f].corners[k])
                        .unwrap_or(Point2::new(chart.origin[0] as f64, chart.origin[1] as f64));
                    let a = [
                        chart.atlas[0] as f64 + (pixel.x - chart.origin[0] as f64 + 0.5) * scale,
                        chart.atlas[1] as f64 + (pixel.y - chart.origin[1] as f64 + 0.5) * scale,
                    ];
                    positions.push(position);
                    uvs.push([(a[0] / w) as f32, (a[1] / h) as f32]);
                    (positions.len() - 1) as u32
                });
            }
            triangles.push(corner);
        }
    }
    // Faces no view sees: grey, all on the centre of the reserved patch.
    let grey = [
        (GREY_PATCH as f64 / 2.0 / w) as f32,
        (GREY_PATCH as f64 / 2.0 / h) as f32,
    ];
    for (f, label) in labels.iter().enumerate() {
        if label.is_none() {
            let t = scene.triangles[f];
            let first = positions.len() as u32;
            for &i in &t {
                positions.push(scene.positions[i as usize]);
                uvs.push(grey);
            }
            triangles.push([first, first + 1, first + 2]);
        }
    }
    Ok(TexturedMesh {
        mesh: Mesh {
            positions: positions.into(),
            triangles: triangles.into(),
            ..Mesh::default()
        },
        uvs: uvs.into(),
        texture,
    })
}

/// Point in triangle (either winding), edges included.
fn inside(p: &Point2<f64>, corners: &[Point2<f64>]) -> bool {
    let side = |a: &Point2<f64>, b: &Point2<f64>| (b - a).perp(&(p - a));
    let (d0, d1, d2) = (
        side(&corners[0], &corners[1]),
        side(&corners[1], &corners[2]),
        side(&corners[2], &corners[0]),
    );
    (d0 >= 0.0 && d1 >= 0.0 && d2 >= 0.0) || (d0 <= 0.0 && d1 <= 0.0 && d2 <= 0.0)
}
