//! The graphcut reconstruction on known geometry: the Stanford bunny, sampled with noise and
//! outliers, each point given the cameras that see it unoccluded.
//! (One plugin crate per test binary: see oracle.rs.)
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use remar_core::{
    abi_stable::std_types::RArc,
    formats::ply_read::read_mesh,
    map::{Keyframe, MapPoint, Observation, SceneMap},
    metrics::mesh::evaluate,
    nalgebra::{Point3, Similarity3, Vector3},
    rng::Pcg32,
    synthetic::{
        raster::{render, Pinhole, TexturedScene},
        trajectory::look_at,
    },
    Camera, RgbImage, Se3,
};
use remar_plugin_recon_graphcut::{reconstruct, Options};

#[test]
fn bunny_with_noise_and_outliers_gives_an_accurate_complete_surface() {
    let path = support::shared_dataset("stanford_bunny").join("bun_zipper_res2.ply");
    let truth = read_mesh(&path).unwrap();
    let tris: Vec<[Point3<f64>; 3]> = truth
        .triangles
        .iter()
        .map(|t| t.map(|i| Point3::from(truth.positions[i as usize].map(f64::from))))
        .collect();
    let (mut min, mut max) = (
        Vector3::repeat(f64::INFINITY),
        Vector3::repeat(f64::NEG_INFINITY),
    );
    for p in truth.positions.iter() {
        let v = Vector3::from(p.map(f64::from));
        min = min.inf(&v);
        max = max.sup(&v);
    }
    let diagonal = (max - min).norm();
    let centre = Point3::from((min + max) / 2.0);

    // 20,000 surface samples with noise of 0.2 % of the diagonal, and 5 % outliers in the box.
    // Each sample keeps its triangle's outward normal: the scan is open at the base, and a
    // camera looking in through those holes would see the inside of the shell, which a solid
    // bunny does not show.
    let mut rng = Pcg32::new(42, 1);
    let areas: Vec<f64> = tris
        .iter()
        .map(|[a, b, c]| (b - a).cross(&(c - a)).norm() / 2.0)
        .collect();
    let total: f64 = areas.iter().sum();
    let mut cumulative = Vec::with_capacity(areas.len());
    let mut sum = 0.0;
    for a in &areas {
        sum += a / total;
        cumulative.push(sum);
    }
    let mut normals: Vec<Option<Vector3<f64>>> = Vec::new();
    let mut points: Vec<Point3<f64>> = (0..20_000)
        .map(|_| {
            let pick = rng.uniform();
            let t = cumulative
                .partition_point(|&c| c < pick)
                .min(tris.len() - 1);
            let [a, b, c] = tris[t];
            let (mut u, mut v) = (rng.uniform(), rng.uniform());
            if u + v > 1.0 {
                (u, v) = (1.0 - u, 1.0 - v);
            }
            normals.push(Some((b - a).cross(&(c - a)).normalize()));
            a + (b - a) * u
                + (c - a) * v
                + Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * (0.002 * diagonal)
        })
        .collect();
    for _ in 0..1000 {
        normals.push(None);
        points.push(Point3::new(
            rng.range(min.x, max.x),
            rng.range(min.y, max.y),
            rng.range(min.z, max.z),
        ));
    }

    // 30 cameras on the sphere's upper half (Fibonacci; the bunny's up is +y), each seeing
    // what its depth buffer does not hide. Not from below: the scan is open at its base, and
    // cameras under the table would look into the shell through those holes.
    let scene = TexturedScene::untextured(&truth);
    let pinhole = Pinhole {
        width: 320,
        height: 240,
        fx: 300.0,
        fy: 300.0,
        cx: 159.5,
        cy: 119.5,
    };
    let camera = Camera::pinhole(
        320,
        240,
        remar_core::Pinhole::ideal(300.0, 300.0, 159.5, 119.5),
    );
    let mut keyframes = Vec::new();
    let mut observations: Vec<Vec<Observation>> = vec![Vec::new(); points.len()];
    for k in 0..30 {
        let up = (f64::from(k) + 0.5) / 30.0;
        let a = f64::from(k) * 2.399963;
        let direction = Vector3::new(
            (1.0 - up * up).sqrt() * a.cos(),
            up,
            (1.0 - up * up).sqrt() * a.sin(),
        );
        // Keep the look-at well defined near the poles.
        let eye = centre
            + Vector3::new(direction.x, direction.y, direction.z.clamp(-0.95, 0.95))
                * (1.6 * diagonal);
        let world_from_camera = look_at(eye, centre, 0.0);
        let (_, depth) = render(&scene, &pinhole, &world_from_camera.inverse(), [0, 0, 0]);
        for (i, p) in points.iter().enumerate() {
            let in_camera = world_from_camera.inverse() * p;
            let Some(pixel) = camera
                .project(&in_camera.coords)
                .filter(|px| camera.contains(px))
            else {
                continue;
            };
            let surface = f64::from(
                *depth
                    .get(pixel.x.round() as u32, pixel.y.round() as u32)
                    .unwrap(),
            );
            let facing = normals[i].is_none_or(|n| n.dot(&(eye - p)) > 0.0);
            if facing && (surface == 0.0 || in_camera.z <= surface + 0.01 * diagonal) {
                observations[i].push(Observation {
                    keyframe_id: k as u64,
                    pixel: [pixel.x, pixel.y],
                });
            }
        }
        keyframes.push(Keyframe {
            id: k as u64,
            timestamp: 0.0,
            world_from_camera: Se3::from_isometry(&world_from_camera),
            camera,
            image: RArc::new(RgbImage::filled(320, 240, [0, 0, 0])),
            revision: 1,
        });
    }
    let map_points: Vec<MapPoint> = points
        .iter()
        .zip(observations)
        .enumerate()
        .map(|(i, (p, o))| MapPoint {
            id: i as u64,
            position: p.coords.into(),
            colour: [200, 200, 200],
            observations: o.into(),
            inliers: 1,
            outliers: 0,
            created_at: 0.0,
            revision: 1,
        })
        .collect();
    let map = SceneMap {
        revision: 1,
        keyframes: keyframes.into(),
        points: map_points.into(),
        removed: Default::default(),
    };

    // As the pipeline does: the default point filters first.
    let (map, steps) =
        remar_core::filters::apply(&map, &remar_core::filters::FilterSpec::default_chain())
            .unwrap();
    eprintln!("bunny: filters {steps:?}");
    // A closed object seen from all around: no long facets to prune (pruning, which the
    // default does for the hull of scenes filmed from inside, would open it).
    let options = Options {
        max_edge_ratio: 0.0,
        ..Options::default()
    };
    let result = reconstruct(&map, &options).unwrap();
    let mesh = &result.mesh;
    let errors = evaluate(
        mesh,
        &truth,
        &Similarity3::identity(),
        0.01 * diagonal,
        20_000,
    )
    .unwrap();
    eprintln!(
        "bunny: {} triangles, accuracy p90 {:.3} % of the diagonal, completeness {:.1} %",
        mesh.triangles.len(),
        100.0 * errors.accuracy_p90_m / diagonal,
        100.0 * errors.completeness
    );
    assert!(
        errors.accuracy_p90_m <= 0.01 * diagonal,
        "accuracy p90 {} > 1 % of {diagonal}",
        errors.accuracy_p90_m
    );
    assert!(
        errors.completeness >= 0.9,
        "completeness {}",
        errors.completeness
    );
    // Closed and manifold: each directed edge once, its reverse present.
    let mut edges = std::collections::HashMap::new();
    for t in mesh.triangles.iter() {
        for k in 0..3 {
            *edges.entry((t[k], t[(k + 1) % 3])).or_insert(0) += 1;
        }
    }
    let non_manifold = edges.values().filter(|&&c| c > 1).count();
    let border = edges
        .keys()
        .filter(|(a, b)| !edges.contains_key(&(*b, *a)))
        .count();
    eprintln!(
        "bunny: {} tetrahedra relabelled and {} vertices split for manifoldness; {non_manifold} non-manifold and {border} border edges",
        result.carved, result.cleanup.split_vertices
    );
    assert_eq!((non_manifold, border), (0, 0));
}
