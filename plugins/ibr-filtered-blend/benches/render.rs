//! Rendering time of the CPU executor: 640×480 views of the synthetic panel from 20 input
//! views over its true mesh, subdivided to at least 100k triangles, in each mode.
//! `cargo bench -p remar-plugin-ibr-filtered-blend`
use std::time::Instant;

use remar_core::{
    roles::{IbrBackend, Plugin},
    synthetic::{SyntheticOptions, SyntheticSequence},
    Mesh, Se3,
};
use remar_plugin_ibr_filtered_blend::{Executor, FilteredBlend, Mode, Options};

/// Splits the first `count` triangles into four at their edge midpoints (T-junctions where
/// a split one meets an unsplit one: sub-pixel cracks, harmless to a timing).
fn subdivide(mesh: &Mesh, count: usize) -> Mesh {
    let mut positions = mesh.positions.to_vec();
    let mut triangles = Vec::with_capacity(mesh.triangles.len() * 4);
    let mut midpoints = std::collections::HashMap::new();
    let mut midpoint = |a: u32, b: u32, positions: &mut Vec<[f32; 3]>| {
        *midpoints.entry((a.min(b), a.max(b))).or_insert_with(|| {
            let (pa, pb) = (positions[a as usize], positions[b as usize]);
            positions.push([0, 1, 2].map(|c| (pa[c] + pb[c]) / 2.0));
            (positions.len() - 1) as u32
        })
    };
    for (i, &[a, b, c]) in mesh.triangles.iter().enumerate() {
        if i >= count {
            triangles.push([a, b, c]);
            continue;
        }
        let ab = midpoint(a, b, &mut positions);
        let bc = midpoint(b, c, &mut positions);
        let ca = midpoint(c, a, &mut positions);
        triangles.extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    Mesh {
        positions: positions.into(),
        triangles: triangles.into(),
        ..Mesh::default()
    }
}

/// 64-bit FNV-1a, enough to tell two renderings apart.
struct Fnv1a(u64);

impl Default for Fnv1a {
    fn default() -> Self {
        Fnv1a(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv1a {
    fn bytes(&mut self, bytes: impl IntoIterator<Item = u8>) {
        for b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    }
}

fn main() {
    // The synthetic default, rendering only the frames used: the views are every tenth
    // frame of the first 200, the poses those half way between them.
    let Ok(sequence) = SyntheticSequence::new(SyntheticOptions::default()) else {
        eprintln!("cannot make the synthetic sequence");
        return;
    };
    let camera = sequence.camera;
    let mut mesh = sequence.scene.mesh.clone();
    // Whole subdivisions while they stay under 100k triangles, then a part of one.
    while mesh.triangles.len() * 4 <= 100_000 {
        mesh = subdivide(&mesh, mesh.triangles.len());
    }
    let missing = 100_000usize.saturating_sub(mesh.triangles.len());
    mesh = subdivide(&mesh, missing.div_ceil(3));
    let (mut views, mut poses) = (Vec::new(), Vec::new());
    for index in (0..200.min(sequence.world_from_camera.len())).step_by(10) {
        views.push(sequence.keyframe(index));
        if let Some(between) = sequence.world_from_camera.get(index + 5) {
            poses.push(Se3::from_isometry(between));
        }
    }
    println!(
        "{} views, {} triangles, {}×{}; per frame over {} poses",
        views.len(),
        mesh.triangles.len(),
        camera.width,
        camera.height,
        poses.len()
    );
    // `cargo bench -p remar-plugin-ibr-filtered-blend -- cpu filtered` times only those.
    let only: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    // The minimum is the steadiest figure on a shared machine; compare builds by it. The
    // digest covers every frame's colour, coverage and depth: an optimisation that leaves
    // it unchanged changed no pixel.
    println!("executor  mode       set_scene_s  min_ms  median_ms  p95_ms  max_ms  digest");
    for (executor, mode) in [Executor::Cpu, Executor::Gpu]
        .into_iter()
        .flat_map(|e| [Mode::Nearest, Mode::Linear, Mode::Filtered].map(|m| (e, m)))
    {
        let names = [
            format!("{executor:?}").to_lowercase(),
            format!("{mode:?}").to_lowercase(),
        ];
        if !only.iter().all(|o| names.contains(o)) {
            continue;
        }
        let Ok(mut ibr) = FilteredBlend::new(Options {
            mode,
            executor,
            ..Options::default()
        }) else {
            return;
        };
        let start = Instant::now();
        if let Err(e) = ibr.set_scene(&mesh, &views) {
            eprintln!("set_scene: {}", e.message());
            return;
        }
        let set_scene_s = start.elapsed().as_secs_f64();
        // The first frame compiles pipelines on some drivers: not counted.
        if let Some(pose) = poses.first() {
            let _ = ibr.render(&camera, pose);
        }
        let mut ms: Vec<f64> = Vec::new();
        let mut digest = Fnv1a::default();
        for pose in &poses {
            let start = Instant::now();
            let view = match ibr.render(&camera, pose) {
                Ok(view) => view,
                Err(e) => {
                    eprintln!("render: {}", e.message());
                    return;
                }
            };
            ms.push(start.elapsed().as_secs_f64() * 1e3);
            digest.bytes(view.image.data().iter().flatten().copied());
            digest.bytes(view.coverage.data().iter().copied());
            digest.bytes(view.depth.data().iter().flat_map(|d| d.to_le_bytes()));
        }
        ms.sort_by(f64::total_cmp);
        let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
        println!(
            "{:<9} {:<10} {set_scene_s:>11.2} {:>7.1} {:>10.1} {:>7.1} {:>7.1}  {:016x}",
            format!("{executor:?}").to_lowercase(),
            format!("{mode:?}").to_lowercase(),
            at(0.0),
            at(0.5),
            at(0.95),
            at(1.0),
            digest.0
        );
        if executor == Executor::Gpu {
            println!("          on {}", ibr.executor());
        }
    }
}
