//! The filtered-blend IBR plugin on the synthetic default: oracle poses, the graphcut mesh of
//! the oracle's points, and frames that are not keyframes as the truth to compare against.
//! (The IBR crate is linked in-process; oracle and graphcut are loaded from their built
//! libraries, since one test binary links at most one plugin crate: see oracle.rs.)
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use std::{path::Path, sync::OnceLock};

use remar_core::{
    abi::{ReconstructionHandle, SlamHandle},
    abi_stable::std_types::{RArc, ROption},
    dataset::{self, DatasetSpec},
    map::{Frame, SceneMap},
    metrics::images::{psnr, ssim},
    rng::Pcg32,
    roles::{IbrBackend, Plugin, Role, SlamCommand},
    synthetic::raster::{self, Pinhole as RasterPinhole, SceneTriangle, TexturedScene},
    Camera, GrayImage, Mesh, Se3,
};
use remar_plugin_ibr_filtered_blend::{Executor, FilteredBlend, Mode, Options};

struct Fixture {
    map: SceneMap,
    mesh: Mesh,
    /// Frames that are not keyframes, evenly spread over the sequence.
    held_out: Vec<Frame>,
}

fn module(role: Role, id: &str) -> remar_core::abi::PluginModuleRef {
    support::built_plugins()
        .into_iter()
        .find(|p| p.role == role && p.id == id)
        .unwrap_or_else(|| panic!("no built {role} plugin `{id}`"))
        .module
}

/// The whole sequence through the oracle and graphcut: the map, its mesh, every frame and
/// the camera.
fn oracle_and_graphcut(spec: &DatasetSpec) -> (SceneMap, Mesh, Vec<Frame>, Camera) {
    let mut data = dataset::open(spec, Path::new(".")).unwrap();
    let mut slam = SlamHandle::new(module(Role::Slam, "oracle"), "").unwrap();
    slam.start(&data.info.camera).unwrap();
    let mut frames = Vec::new();
    while let Some(frame) = data.next_frame() {
        let frame = frame.unwrap();
        slam.track(&frame).unwrap();
        frames.push(frame);
    }
    slam.command(SlamCommand::Finish).unwrap();
    let map = slam.snapshot().unwrap();
    let mut recon =
        ReconstructionHandle::new(module(Role::Reconstruction, "graphcut"), "").unwrap();
    let mesh = recon.build(&map).unwrap();
    (map, mesh, frames, data.info.camera)
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let spec: DatasetSpec = toml::from_str("kind = \"synthetic\"").unwrap();
        let (map, mesh, frames, _) = oracle_and_graphcut(&spec);
        let others: Vec<Frame> = frames
            .into_iter()
            .filter(|f| {
                !map.keyframes
                    .iter()
                    .any(|k| (k.timestamp - f.timestamp).abs() < 1e-9)
            })
            .collect();
        let step = others.len() as f64 / 20.0;
        let held_out = (0..20)
            .map(|i| others[(i as f64 * step + step / 2.0) as usize].clone())
            .collect();
        Fixture {
            map,
            mesh,
            held_out,
        }
    })
}

/// The CPU reference in a mode: the scores below are its figures; the GPU test compares.
fn cpu(mode: Mode) -> Options {
    Options {
        mode,
        executor: Executor::Cpu,
        ..Options::default()
    }
}

fn renderer(mode: Mode) -> FilteredBlend {
    renderer_of(&fixture().mesh, cpu(mode))
}

fn renderer_of(mesh: &Mesh, options: Options) -> FilteredBlend {
    let mut ibr = FilteredBlend::new(options).unwrap();
    ibr.set_scene(mesh, &fixture().map.keyframes).unwrap();
    ibr
}

/// The mesh with every vertex moved by Gaussian noise of `sigma` (map units) per axis.
fn perturbed(mesh: &Mesh, sigma: f64) -> Mesh {
    let mut rng = Pcg32::new(7, 3);
    let mut out = mesh.clone();
    for p in out.positions.iter_mut() {
        for c in p.iter_mut() {
            *c += (rng.gaussian() * sigma) as f32;
        }
    }
    out
}

struct Scores {
    psnr: f64,
    ssim: f64,
    coverage: f64,
}

/// Mean PSNR, SSIM and coverage over the held-out frames, each on its covered pixels.
fn score(mode: Mode) -> Scores {
    score_with(&mut renderer(mode), &format!("{mode:?}"))
}

fn score_with(ibr: &mut FilteredBlend, name: &str) -> Scores {
    let fixture = fixture();
    let camera = fixture.map.keyframes[0].camera;
    let (mut p, mut s, mut c) = (0.0, 0.0, 0.0);
    for frame in &fixture.held_out {
        let ROption::RSome(pose) = frame.ground_truth else {
            panic!("synthetic frame {} has no ground truth", frame.index)
        };
        let view = ibr.render(&camera, &pose).unwrap();
        // REMAR_IBR_DUMP=folder keeps the renderings and the truth, to look at.
        if let Some(dir) = std::env::var_os("REMAR_IBR_DUMP") {
            let dir = Path::new(&dir);
            std::fs::create_dir_all(dir).unwrap();
            let name_of = name;
            let name = |what: &str| dir.join(format!("{:04}-{what}.png", frame.index));
            view.image.write_png(&name(name_of)).unwrap();
            frame.image.write_png(&name("truth")).unwrap();
        }
        p += psnr(&view.image, &frame.image, &view.coverage).unwrap();
        s += ssim(&view.image, &frame.image, &view.coverage).unwrap();
        c += covered(&view.coverage);
    }
    let n = fixture.held_out.len() as f64;
    Scores {
        psnr: p / n,
        ssim: s / n,
        coverage: c / n,
    }
}

fn covered(mask: &GrayImage) -> f64 {
    mask.data().iter().filter(|m| **m > 0).count() as f64 / mask.data().len() as f64
}

#[test]
fn rendering_at_a_keyframe_reproduces_it() {
    let fixture = fixture();
    let mut ibr = renderer(Mode::Filtered);
    for keyframe in fixture.map.keyframes.iter().step_by(3) {
        let view = ibr
            .render(&keyframe.camera, &keyframe.world_from_camera)
            .unwrap();
        let db = psnr(&view.image, &keyframe.image, &view.coverage).unwrap();
        let share = covered(&view.coverage);
        eprintln!(
            "keyframe {}: PSNR {db:.1} dB over {:.1} % covered",
            keyframe.id,
            share * 100.0
        );
        assert!(db >= 35.0, "keyframe {}: PSNR {db:.2} dB", keyframe.id);
        assert!(share > 0.5, "keyframe {}: {share} covered", keyframe.id);
    }
}

/// With the graphcut mesh the geometry is far more precise than the keyframes are apart,
/// so there is little ghosting to remove: filtered blending must cost little against linear
/// blending and still beat the single nearest view.
#[test]
fn filtered_blending_on_the_reconstructed_mesh_costs_little_and_beats_the_nearest_view() {
    let nearest = score(Mode::Nearest);
    let linear = score(Mode::Linear);
    let filtered = score(Mode::Filtered);
    for (name, s) in [
        ("nearest", &nearest),
        ("linear", &linear),
        ("filtered", &filtered),
    ] {
        eprintln!(
            "{name}: PSNR {:.2} dB, SSIM {:.4}, coverage {:.1} %",
            s.psnr,
            s.ssim,
            s.coverage * 100.0
        );
    }
    compare_modes(&nearest, &linear, &filtered, -0.005);
    assert!(filtered.coverage > 0.9, "coverage {}", filtered.coverage);
}

/// Filtered blending's SSIM beats the nearest view, and linear blending's by at least
/// `ssim_margin` (negative: may lose by that much); its PSNR is within 1 dB of linear's.
fn compare_modes(nearest: &Scores, linear: &Scores, filtered: &Scores, ssim_margin: f64) {
    assert!(
        filtered.ssim > linear.ssim + ssim_margin,
        "SSIM {} vs linear {}",
        filtered.ssim,
        linear.ssim
    );
    assert!(
        filtered.ssim > nearest.ssim,
        "SSIM {} vs nearest {}",
        filtered.ssim,
        nearest.ssim
    );
    assert!(
        filtered.psnr >= linear.psnr - 1.0,
        "PSNR {} vs linear {}",
        filtered.psnr,
        linear.psnr
    );
}

#[test]
fn bad_scenes_and_poses_are_refused_with_what_is_wrong() {
    let fixture = fixture();
    let mut ibr = FilteredBlend::new(Options::default()).unwrap();
    let camera = fixture.map.keyframes[0].camera;
    let error = ibr.render(&camera, &Se3::default()).unwrap_err();
    assert!(error.message().contains("set_scene"), "{error}");

    let error = ibr
        .set_scene(&Mesh::default(), &fixture.map.keyframes)
        .unwrap_err();
    assert!(error.message().contains("no triangles"), "{error}");

    let mut wrong_size = fixture.map.keyframes[..2].to_vec();
    wrong_size[1].image = RArc::new(remar_core::RgbImage::filled(320, 240, [0, 0, 0]));
    let error = ibr.set_scene(&fixture.mesh, &wrong_size).unwrap_err();
    let id = wrong_size[1].id;
    assert!(
        error.message().contains(&format!("keyframe {id}")),
        "{error}"
    );
    assert!(error.message().contains("320×240"), "{error}");

    let mut nan_pose = fixture.map.keyframes[..2].to_vec();
    nan_pose[0].world_from_camera.translation[1] = f64::NAN;
    let error = ibr.set_scene(&fixture.mesh, &nan_pose).unwrap_err();
    assert!(error.message().contains("not a finite"), "{error}");

    ibr.set_scene(&fixture.mesh, &fixture.map.keyframes)
        .unwrap();
    let mut pose = fixture.map.keyframes[0].world_from_camera;
    pose.rotation_xyzw[3] = f64::NAN;
    let error = ibr.render(&camera, &pose).unwrap_err();
    assert!(error.message().contains("the view to render"), "{error}");
}

#[test]
fn rendering_repeats_exactly_and_update_keeps_the_views() {
    let fixture = fixture();
    let mut ibr = renderer(Mode::Filtered);
    let frame = &fixture.held_out[7];
    let ROption::RSome(pose) = frame.ground_truth else {
        panic!("no ground truth")
    };
    let camera = fixture.map.keyframes[0].camera;
    let first = ibr.render(&camera, &pose).unwrap();
    ibr.update(&fixture.mesh, &fixture.map.keyframes).unwrap();
    let again = ibr.render(&camera, &pose).unwrap();
    assert_eq!(first.image, again.image);
    assert_eq!(first.coverage, again.coverage);
    // Fewer views: the same pixels can only lose coverage, never gain it.
    ibr.update(&fixture.mesh, &fixture.map.keyframes[..2])
        .unwrap();
    let fewer = ibr.render(&camera, &pose).unwrap();
    assert!(covered(&fewer.coverage) <= covered(&first.coverage));
}

/// Geometry off by 5 cm (vertex noise, seeded) and an uncertainty bound that says so: now
/// the views disagree and filtered blending must beat both baselines on SSIM. (At 1 cm and
/// 3 cm of noise linear blending still wins here: the keyframes are 4 cm apart, too close
/// for such errors to ghost.)
#[test]
fn filtered_blending_removes_the_ghosts_of_imprecise_geometry() {
    let sigma = 0.05;
    let mesh = perturbed(&fixture().mesh, sigma);
    let mut results = Vec::new();
    for mode in [Mode::Nearest, Mode::Linear, Mode::Filtered] {
        let options = Options {
            depth_uncertainty: sigma,
            depth_uncertainty_ratio: 0.0,
            ..cpu(mode)
        };
        let s = score_with(&mut renderer_of(&mesh, options), &format!("noisy-{mode:?}"));
        eprintln!(
            "noisy {mode:?}: PSNR {:.2} dB, SSIM {:.4}, coverage {:.1} %",
            s.psnr,
            s.ssim,
            s.coverage * 100.0
        );
        results.push(s);
    }
    compare_modes(&results[0], &results[1], &results[2], 0.0);
}

/// Leave-one-out on the Middlebury temple ring: the oracle triangulates points from the true
/// cameras, graphcut meshes them, and each of the 16 views is rendered from the others.
#[test]
fn middlebury_temple_leave_one_out() {
    let path = support::shared_dataset("middlebury_temple_sparse_ring");
    let mut spec: DatasetSpec = toml::from_str("kind = \"middlebury\"").unwrap();
    spec.path = Some(path);
    let (map, mesh, frames, camera) = oracle_and_graphcut(&spec);
    eprintln!(
        "temple: {} keyframes, {} points, mesh of {} triangles",
        map.keyframes.len(),
        map.points.len(),
        mesh.triangles.len()
    );
    let mut results = Vec::new();
    for mode in [Mode::Nearest, Mode::Linear, Mode::Filtered] {
        let (mut p, mut s, mut c, mut n) = (0.0, 0.0, 0.0, 0.0);
        for frame in &frames {
            let others: Vec<_> = map
                .keyframes
                .iter()
                .filter(|k| (k.timestamp - frame.timestamp).abs() > 1e-9)
                .cloned()
                .collect();
            let mut ibr = FilteredBlend::new(cpu(mode)).unwrap();
            ibr.set_scene(&mesh, &others).unwrap();
            let ROption::RSome(pose) = frame.ground_truth else {
                panic!("view {} has no pose", frame.index)
            };
            let view = ibr.render(&camera, &pose).unwrap();
            c += covered(&view.coverage);
            if let (Ok(db), Ok(ss)) = (
                psnr(&view.image, &frame.image, &view.coverage),
                ssim(&view.image, &frame.image, &view.coverage),
            ) {
                p += db;
                s += ss;
                n += 1.0;
            }
        }
        let scores = Scores {
            psnr: p / n,
            ssim: s / n,
            coverage: c / frames.len() as f64,
        };
        eprintln!(
            "temple {mode:?}: PSNR {:.2} dB, SSIM {:.4}, coverage {:.1} % over {n} views",
            scores.psnr,
            scores.ssim,
            scores.coverage * 100.0
        );
        results.push(scores);
    }
    let (nearest, linear, filtered) = (&results[0], &results[1], &results[2]);
    // The temple fills about a sixth of each image; the rest is black backdrop.
    assert!(filtered.coverage > 0.12, "coverage {}", filtered.coverage);
    assert!(
        linear.psnr > nearest.psnr,
        "PSNR {} vs nearest {}",
        linear.psnr,
        nearest.psnr
    );
    assert!(
        filtered.psnr >= linear.psnr - 1.0,
        "PSNR {} vs linear {}",
        filtered.psnr,
        linear.psnr
    );
}

#[test]
fn baked_model_is_valid_gltf_and_looks_like_the_frames() {
    let fixture = fixture();
    let mut ibr = renderer(Mode::Filtered);
    let start = std::time::Instant::now();
    let model = ibr.bake().unwrap();
    let bake_s = start.elapsed().as_secs_f64();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.glb");
    remar_core::formats::glb::write(&path, &model, &[]).unwrap();
    let bytes = std::fs::metadata(&path).unwrap().len();
    let report = support::validate_glb(&path);
    eprintln!(
        "baked in {bake_s:.2} s: {} triangles, {}×{} atlas, {bytes} bytes; validator: {}",
        model.mesh.triangles.len(),
        model.texture.width(),
        model.texture.height(),
        report["issues"]
    );
    assert_eq!(report["issues"]["numErrors"], 0, "{}", report["issues"]);
    assert_eq!(model.mesh.triangles.len(), fixture.mesh.triangles.len());

    // The baked model rendered at the held-out frames, against what the camera saw.
    let scene = TexturedScene {
        vertices: model
            .mesh
            .positions
            .iter()
            .map(|p| p.map(f64::from))
            .collect(),
        triangles: model
            .mesh
            .triangles
            .iter()
            .map(|t| SceneTriangle {
                vertices: *t,
                uvs: t.map(|i| model.uvs[i as usize].map(f64::from)),
                texture: 0,
                shade: 1.0,
            })
            .collect(),
        textures: vec![model.texture.clone()],
    };
    let camera = fixture.map.keyframes[0].camera;
    let pinhole = RasterPinhole::of(&camera);
    let mut total = 0.0;
    for frame in &fixture.held_out {
        let ROption::RSome(pose) = frame.ground_truth else {
            panic!("no ground truth")
        };
        let (image, depth) =
            raster::render(&scene, &pinhole, &pose.to_isometry().inverse(), [0, 0, 0]);
        let mask = GrayImage::from_vec(
            camera.width,
            camera.height,
            depth
                .data()
                .iter()
                .map(|d| if *d > 0.0 { 255 } else { 0 })
                .collect(),
        )
        .unwrap();
        total += psnr(&image, &frame.image, &mask).unwrap();
    }
    let mean = total / fixture.held_out.len() as f64;
    eprintln!("baked model at the held-out frames: PSNR {mean:.2} dB");
    assert!(mean >= 30.0, "PSNR {mean}");
}

/// The GPU executor against the CPU reference, every mode, on held-out frames: the same
/// pixels covered (up to rasterisation at silhouettes) and colours within a grey level on
/// average. Needs a wgpu adapter: Mesa's lavapipe (`apt-get install mesa-vulkan-drivers`)
/// where there is no GPU.
#[test]
fn gpu_executor_matches_the_cpu_reference() {
    let fixture = fixture();
    // The same scene seen through TUM freiburg1's lens model: the images do not match it,
    // but both executors must project alike.
    let distorted = |camera: Camera| {
        let (fx, fy, cx, cy) = camera.intrinsics();
        Camera::pinhole(
            camera.width,
            camera.height,
            remar_core::Pinhole {
                k1: 0.262383,
                k2: -0.953104,
                p1: -0.005358,
                p2: 0.002628,
                k3: 1.163314,
                ..remar_core::Pinhole::ideal(fx, fy, cx, cy)
            },
        )
    };
    let lens_keyframes: Vec<_> = fixture
        .map
        .keyframes
        .iter()
        .map(|k| remar_core::Keyframe {
            camera: distorted(k.camera),
            ..k.clone()
        })
        .collect();
    let camera = fixture.map.keyframes[0].camera;
    // The lens case is no copy of the plain one: the same pose renders otherwise.
    let ROption::RSome(pose) = fixture.held_out[0].ground_truth else {
        panic!("no ground truth")
    };
    let mut plain = FilteredBlend::new(cpu(Mode::Filtered)).unwrap();
    plain
        .set_scene(&fixture.mesh, &fixture.map.keyframes)
        .unwrap();
    let mut lens = FilteredBlend::new(cpu(Mode::Filtered)).unwrap();
    lens.set_scene(&fixture.mesh, &lens_keyframes).unwrap();
    let (a, b) = (
        plain.render(&camera, &pose).unwrap(),
        lens.render(&distorted(camera), &pose).unwrap(),
    );
    let changed = a
        .image
        .data()
        .iter()
        .zip(b.image.data())
        .filter(|(p, q)| p != q)
        .count();
    assert!(
        changed > a.image.data().len() / 4,
        "{changed} pixels differ"
    );
    let cases = [
        ("nearest", Mode::Nearest, &fixture.map.keyframes[..], camera),
        ("linear", Mode::Linear, &fixture.map.keyframes[..], camera),
        (
            "filtered",
            Mode::Filtered,
            &fixture.map.keyframes[..],
            camera,
        ),
        (
            "filtered, distorted",
            Mode::Filtered,
            &lens_keyframes[..],
            distorted(camera),
        ),
    ];
    for (name, mode, keyframes, camera) in cases {
        let options = |executor| Options {
            mode,
            executor,
            ..Options::default()
        };
        let mut cpu = FilteredBlend::new(options(Executor::Cpu)).unwrap();
        cpu.set_scene(&fixture.mesh, keyframes).unwrap();
        let mut gpu = FilteredBlend::new(options(Executor::Gpu)).unwrap();
        gpu.set_scene(&fixture.mesh, keyframes).unwrap_or_else(|e| {
            panic!(
                "{e} (without a GPU, install Mesa's lavapipe: apt-get install mesa-vulkan-drivers)"
            )
        });
        let (mut differences, mut both, mut either, mut disagree) = (0.0, 0usize, 0usize, 0usize);
        for frame in fixture.held_out.iter().step_by(4) {
            let ROption::RSome(pose) = frame.ground_truth else {
                panic!("no ground truth")
            };
            let a = cpu.render(&camera, &pose).unwrap();
            let b = gpu.render(&camera, &pose).unwrap();
            assert!(gpu.executor().starts_with("gpu"), "{}", gpu.executor());
            for i in 0..a.coverage.data().len() {
                let (ca, cb) = (a.coverage.data()[i] > 0, b.coverage.data()[i] > 0);
                either += usize::from(ca || cb);
                disagree += usize::from(ca != cb);
                if ca && cb {
                    both += 1;
                    let (pa, pb) = (a.image.data()[i], b.image.data()[i]);
                    differences += (0..3)
                        .map(|c| f64::from(pa[c].abs_diff(pb[c])))
                        .sum::<f64>()
                        / 3.0;
                }
            }
        }
        let mad = differences / both as f64;
        let disagreement = disagree as f64 / either as f64;
        eprintln!(
            "{name}: {} against CPU: mean absolute difference {mad:.3} grey levels, coverage differs on {:.3} % of pixels",
            gpu.executor(),
            disagreement * 100.0
        );
        assert!(mad < 1.0, "{name}: mean absolute difference {mad}");
        assert!(
            disagreement < 0.005,
            "{name}: coverage differs on {disagreement}"
        );
    }
}
