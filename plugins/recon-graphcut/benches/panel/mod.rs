//! A SLAM-like map for the benchmarks: points on the synthetic control panel's surfaces with
//! 1 mm of noise, each seen by `rays` of 30 cameras along the default hand-held path.
use remar_core::{
    abi_stable::std_types::RArc,
    map::{Keyframe, MapPoint, Observation, SceneMap},
    metrics::mesh::sample_surface,
    nalgebra::Point3,
    rng::Pcg32,
    synthetic::{scene, trajectory},
    Camera, Pinhole, RgbImage, Se3,
};

pub fn panel_map(points: usize, rays: usize, seed: u64) -> SceneMap {
    let truth = scene::control_panel(seed).mesh;
    let tris: Vec<[Point3<f64>; 3]> = truth
        .triangles
        .iter()
        .map(|t| t.map(|i| Point3::from(truth.positions[i as usize].map(f64::from))))
        .collect();
    let camera = Camera::pinhole(640, 480, Pinhole::ideal(525.0, 525.0, 319.5, 239.5));
    let poses = trajectory::hand_held(
        300,
        30.0,
        scene::PANEL_CENTRE,
        &trajectory::TrajectoryOptions::default(),
    );
    let keyframes: Vec<Keyframe> = poses
        .iter()
        .step_by(10)
        .enumerate()
        .map(|(k, pose)| Keyframe {
            id: k as u64,
            timestamp: k as f64 / 3.0,
            world_from_camera: Se3::from_isometry(pose),
            camera,
            image: RArc::new(RgbImage::filled(1, 1, [0, 0, 0])),
            revision: 1,
        })
        .collect();
    let mut rng = Pcg32::new(seed, 9);
    let mut map_points = Vec::with_capacity(points);
    let mut batch = 0;
    while map_points.len() < points {
        batch += 1;
        for p in sample_surface(&tris, points, seed + batch) {
            if map_points.len() == points {
                break;
            }
            let p = p + remar_core::nalgebra::Vector3::new(
                rng.gaussian(),
                rng.gaussian(),
                rng.gaussian(),
            ) * 0.001;
            let seen: Vec<usize> = poses
                .iter()
                .step_by(10)
                .enumerate()
                .filter(|(_, pose)| {
                    let in_camera = pose.inverse() * p;
                    camera
                        .project(&in_camera.coords)
                        .is_some_and(|px| camera.contains(&px))
                })
                .map(|(k, _)| k)
                .collect();
            if seen.len() < rays {
                continue;
            }
            // `rays` of the cameras that see it, spread over the path.
            let observations: Vec<Observation> = (0..rays)
                .map(|r| Observation {
                    keyframe_id: seen[r * seen.len() / rays] as u64,
                    pixel: [0.0, 0.0],
                })
                .collect();
            map_points.push(MapPoint {
                id: map_points.len() as u64,
                position: [p.x, p.y, p.z],
                colour: [128, 128, 128],
                observations: observations.into(),
                inliers: 10,
                outliers: 0,
                created_at: 0.0,
                revision: 1,
            });
        }
    }
    SceneMap {
        revision: 1,
        keyframes: keyframes.into(),
        points: map_points.into(),
        removed: Default::default(),
    }
}
