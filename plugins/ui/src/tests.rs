use remar_core::{
    element_texture::{self, TextureOptions},
    instructions::{
        Anchor, ControlElement, ElementTransform, Instructions, Motion, Pivot, Repeat, Shape,
    },
    nalgebra::{Isometry3, Point3, Vector3},
    roles::RenderedView,
    Camera, DepthImage, GrayImage, Pinhole, RgbImage, Se3,
};

use super::*;

fn camera() -> Camera {
    Camera::pinhole(160, 120, Pinhole::ideal(150.0, 150.0, 79.5, 59.5))
}

/// An element 1 m in front of the camera at the origin, facing it.
fn element(shape: Shape, motion: Motion) -> ControlElement {
    ControlElement {
        id: "e".into(),
        label: None,
        shape,
        anchor: Anchor {
            position: [0.0, 0.0, 1.0],
            normal: [0.0, 0.0, -1.0],
            axis: [1.0, 0.0, 0.0],
        },
        width: 0.2,
        height: 0.2,
        pivot: Pivot::Centre,
        texture: None,
        motion,
    }
}

/// The CPU path unless the options name another.
fn overlay(options: Options, elements: Vec<ControlElement>) -> Overlay {
    let options = Options {
        executor: match options.executor {
            Executor::Auto => Executor::Cpu,
            other => other,
        },
        ..options
    };
    let mut overlay = Overlay::new(options).unwrap();
    overlay
        .set_instructions(&Instructions::new(elements))
        .unwrap();
    overlay
}

fn draw(
    overlay: &mut Overlay,
    camera: &Camera,
    time_s: f64,
    depth: Option<&DepthImage>,
) -> RgbImage {
    let frame = RgbImage::filled(camera.width, camera.height, [0, 0, 0]);
    overlay
        .draw_over_frame(
            &frame,
            camera,
            &Se3::from_isometry(&Isometry3::identity()),
            time_s,
            depth,
        )
        .unwrap()
}

fn changed(image: &RgbImage) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    for y in 0..image.height() {
        for x in 0..image.width() {
            if image.get(x, y) != Some(&[0, 0, 0]) {
                out.push((x, y));
            }
        }
    }
    out
}

fn centroid(pixels: &[(u32, u32)]) -> (f64, f64) {
    let n = pixels.len() as f64;
    let sx: f64 = pixels.iter().map(|p| f64::from(p.0)).sum();
    let sy: f64 = pixels.iter().map(|p| f64::from(p.1)).sum();
    (sx / n, sy / n)
}

#[test]
fn a_facing_element_is_filled_outlined_and_nothing_else_changes() {
    let options = Options::default();
    let mut overlay = overlay(
        options.clone(),
        vec![element(Shape::Rectangle, Motion::None)],
    );
    let image = draw(&mut overlay, &camera(), 0.0, None);
    // 0.2 m at 1 m with f = 150: 30 px square about the centre.
    let pixels = changed(&image);
    let (cx, cy) = centroid(&pixels);
    assert!(
        (cx - 79.5).abs() < 0.5 && (cy - 59.5).abs() < 0.5,
        "{cx} {cy}"
    );
    assert!(
        (pixels.len() as f64 - 900.0).abs() < 70.0,
        "{}",
        pixels.len()
    );
    let blend = |c: u8| (f64::from(c) * options.fill_opacity).round() as u8;
    assert_eq!(image.get(80, 60), Some(&options.fill_colour.map(blend)));
    // Just inside the left edge (x ≈ 64.5): the outline.
    assert_eq!(image.get(66, 60), Some(&options.outline_colour));
    assert_eq!(image.get(60, 60), Some(&[0, 0, 0]));
}

#[test]
fn distortion_moves_the_element_where_the_lens_puts_its_anchor() {
    let mut camera = camera();
    if let remar_core::CameraModel::Pinhole(p) = &mut camera.model {
        p.k1 = -0.4;
        p.k2 = 0.1;
    }
    let mut e = element(Shape::Circle, Motion::None);
    e.anchor.position = [0.35, 0.3, 1.0];
    e.width = 0.06;
    e.height = 0.06;
    let mut overlay = overlay(Options::default(), vec![e]);
    let image = draw(&mut overlay, &camera, 0.0, None);
    let (cx, cy) = centroid(&changed(&image));
    let anchor = camera.project(&Vector3::new(0.35, 0.3, 1.0)).unwrap();
    let pinhole = camera
        .without_distortion()
        .project(&Vector3::new(0.35, 0.3, 1.0))
        .unwrap();
    assert!((anchor - pinhole).norm() > 3.0, "the lens must matter here");
    assert!(
        (cx - anchor.x).abs() < 0.6 && (cy - anchor.y).abs() < 0.6,
        "drawn at ({cx}, {cy}), the lens puts the anchor at {anchor}"
    );
}

#[test]
fn an_element_behind_the_model_is_hidden_or_faint() {
    let nearer = DepthImage::filled(160, 120, 0.5);
    let level = |options: Options| {
        let mut overlay = overlay(options, vec![element(Shape::Circle, Motion::None)]);
        draw(&mut overlay, &camera(), 0.0, Some(&nearer))
            .get(80, 60)
            .copied()
    };
    let hidden = level(Options {
        occluded: Occluded::Hide,
        ..Options::default()
    });
    assert_eq!(hidden, Some([0, 0, 0]));
    let faint = level(Options::default()).unwrap();
    let full = {
        let mut overlay = overlay(
            Options::default(),
            vec![element(Shape::Circle, Motion::None)],
        );
        draw(
            &mut overlay,
            &camera(),
            0.0,
            Some(&DepthImage::filled(160, 120, 1.0)),
        )
        .get(80, 60)
        .copied()
        .unwrap()
    };
    assert!(
        faint[0] > 0 && faint[0] < full[0] / 2,
        "{faint:?} against {full:?}"
    );
}

#[test]
fn a_turning_octagon_moves_and_comes_back() {
    let motion = Motion::Continuous {
        start: ElementTransform::default(),
        end: ElementTransform {
            rotation_deg: 22.5,
            ..ElementTransform::default()
        },
        duration_s: 1.0,
        repeat: Repeat::PingPong,
    };
    let mut overlay = overlay(Options::default(), vec![element(Shape::Octagon, motion)]);
    let start = draw(&mut overlay, &camera(), 0.0, None);
    let turned = draw(&mut overlay, &camera(), 1.0, None);
    let back = draw(&mut overlay, &camera(), 2.0, None);
    assert_eq!(start, back);
    let differing = start
        .data()
        .iter()
        .zip(turned.data())
        .filter(|(a, b)| a != b)
        .count();
    assert!(differing > 40, "{differing} pixels differ");
}

#[test]
fn a_texture_shows_through_the_fill() {
    let mut e = element(Shape::Rectangle, Motion::None);
    let (texture_camera, _, _) = element_texture::texture_camera(&e, 16);
    let (w, h) = (texture_camera.width, texture_camera.height);
    let view = RenderedView {
        image: RgbImage::filled(w, h, [0, 200, 0]),
        coverage: GrayImage::filled(w, h, 255),
        depth: DepthImage::filled(w, h, 1.0),
    };
    let options = TextureOptions {
        size_px: 16,
        red_gain: 1.0,
        other_gain: 1.0,
    };
    e.texture = Some(element_texture::cut(&e, &view, &options).unwrap());
    let mut overlay = overlay(
        Options {
            fill_opacity: 1.0,
            ..Options::default()
        },
        vec![e],
    );
    let image = draw(&mut overlay, &camera(), 0.0, None);
    assert_eq!(image.get(80, 60), Some(&[0, 200, 0]));
}

#[test]
fn bad_frames_poses_and_textures_are_refused() {
    let mut overlay = overlay(
        Options::default(),
        vec![element(Shape::Circle, Motion::None)],
    );
    let small = RgbImage::filled(10, 10, [0; 3]);
    let error = overlay
        .draw_over_frame(
            &small,
            &camera(),
            &Se3::from_isometry(&Isometry3::identity()),
            0.0,
            None,
        )
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("10×10") && error.contains("160×120"),
        "{error}"
    );
    let frame = RgbImage::filled(160, 120, [0; 3]);
    let mut nan = Isometry3::<f64>::identity();
    nan.translation.vector.x = f64::NAN;
    let error = overlay
        .draw_over_frame(&frame, &camera(), &Se3::from_isometry(&nan), 0.0, None)
        .unwrap_err()
        .to_string();
    assert!(error.contains("world_from_camera"), "{error}");
    let mut e = element(Shape::Circle, Motion::None);
    e.texture = Some(remar_core::instructions::ElementTexture {
        width: 4,
        height: 4,
        png_base64: "AAAA".into(),
        red_gain: 1.0,
        other_gain: 1.0,
    });
    let error = Overlay::new(Options::default())
        .unwrap()
        .set_instructions(&Instructions::new(vec![e]))
        .unwrap_err()
        .to_string();
    assert!(error.contains("\"e\"") && error.contains("PNG"), "{error}");
    let error = Overlay::new(Options {
        fill_opacity: 1.5,
        ..Options::default()
    })
    .err()
    .map(|e| e.to_string())
    .unwrap_or_default();
    assert!(error.contains("fill_opacity"), "{error}");
}

#[test]
fn far_elements_are_drawn_first() {
    let mut near = element(Shape::Rectangle, Motion::None);
    near.id = "near".into();
    near.anchor.position = [0.0, 0.0, 0.8];
    let far = element(Shape::Rectangle, Motion::None);
    let options = Options {
        fill_opacity: 1.0,
        fill_colour: [10, 20, 30],
        ..Options::default()
    };
    for order in [
        vec![near.clone(), far.clone()],
        vec![far.clone(), near.clone()],
    ] {
        let mut overlay = overlay(options.clone(), order);
        let image = draw(&mut overlay, &camera(), 0.0, None);
        assert_eq!(image.get(80, 60), Some(&[10, 20, 30]));
        // The near element's outline is on top at its edge (x ≈ 60.75 + 1).
        assert_eq!(image.get(62, 60), Some(&options.outline_colour));
    }
    let _ = Point3::<f64>::origin();
}

/// The synthetic scene's elements, textured, over its frames with the model's depth, drawn
/// by both paths: a pinhole and TUM freiburg1's lens, over a cycle of their motions.
#[test]
fn the_gpu_path_matches_the_cpu_path() {
    use remar_core::synthetic::{raster, SyntheticOptions, SyntheticSequence};
    let sequence = SyntheticSequence::new(SyntheticOptions {
        frames: 90,
        ..SyntheticOptions::default()
    })
    .unwrap();
    let mut elements = sequence.scene.instructions.elements.clone();
    for (i, element) in elements.iter_mut().enumerate() {
        let (camera, _, _) = element_texture::texture_camera(element, 32);
        let (w, h) = (camera.width, camera.height);
        // A texture with structure, so sampling differences would show.
        let image = RgbImage::from_vec(
            w,
            h,
            (0..w * h)
                .map(|p| [(p % w * 7) as u8, (p / w * 5) as u8, (40 * i) as u8])
                .collect(),
        )
        .unwrap();
        let view = RenderedView {
            image,
            coverage: GrayImage::filled(w, h, 255),
            depth: DepthImage::filled(w, h, 1.0),
        };
        let options = TextureOptions {
            size_px: 32,
            ..TextureOptions::default()
        };
        element.texture = Some(element_texture::cut(element, &view, &options).unwrap());
    }
    // And a concave polygon, drawn by the general distance.
    let mut polygon = elements[2].clone();
    polygon.id = "arrow".into();
    polygon.shape = Shape::Polygon(vec![
        [-0.5, -0.2],
        [0.1, -0.2],
        [0.1, -0.5],
        [0.5, 0.0],
        [0.1, 0.5],
        [0.1, 0.2],
        [-0.5, 0.2],
    ]);
    polygon.anchor.position[0] += 0.2;
    polygon.width = 0.08;
    polygon.texture = None;
    elements.push(polygon);
    let lens = {
        let mut camera = sequence.camera;
        if let remar_core::CameraModel::Pinhole(p) = &mut camera.model {
            (p.k1, p.k2, p.p1, p.p2, p.k3) = (0.262383, -0.953104, -0.005358, 0.002628, 1.163314);
        }
        camera
    };
    for occluded in [Occluded::Faint, Occluded::Hide] {
        for camera in [sequence.camera, lens] {
            let options = |executor| Options {
                executor,
                occluded,
                ..Options::default()
            };
            let mut cpu = overlay(options(Executor::Cpu), elements.clone());
            let mut gpu = overlay(options(Executor::Gpu), elements.clone());
            let pinhole = raster::Pinhole::of(&sequence.camera);
            let (mut sum, mut count, mut large, mut drawn) = (0.0, 0usize, 0usize, 0usize);
            for index in (0..90).step_by(9) {
                let frame = sequence.render(index).image;
                let world_from_camera = sequence.world_from_camera[index];
                let (depth, _) = raster::render_depth_and_ids(
                    &sequence.scene.mesh.positions,
                    &sequence.scene.mesh.triangles,
                    &pinhole,
                    &world_from_camera.inverse(),
                );
                let pose = Se3::from_isometry(&world_from_camera);
                let t = sequence.timestamp(index);
                let a = cpu
                    .draw_over_frame(&frame, &camera, &pose, t, Some(&depth))
                    .unwrap();
                let b = gpu.draw_over_frame(&frame, &camera, &pose, t, Some(&depth)).unwrap_or_else(|e| {
                    panic!("{e} (without a GPU, install Mesa's lavapipe: apt-get install mesa-vulkan-drivers)")
                });
                assert!(gpu.executor().starts_with("gpu"), "{}", gpu.executor());
                for ((p, q), r) in a.data().iter().zip(b.data()).zip(frame.data()) {
                    if p == r && q == r {
                        continue;
                    }
                    drawn += 1;
                    for c in 0..3 {
                        let d = (f64::from(p[c]) - f64::from(q[c])).abs();
                        sum += d;
                        count += 1;
                        large += usize::from(d > 8.0);
                    }
                }
            }
            // Over the pixels either path drew on.
            let mad = sum / count as f64;
            eprintln!(
                "{occluded:?}, lens {}: {drawn} pixels drawn, mean absolute difference {mad:.4}, {large} values differ by more than 8",
                camera.has_distortion()
            );
            // f32 on the GPU against f64 on the CPU: edges and rounding differ by a level
            // here and there, whole pixels hardly ever.
            assert!(
                drawn > 10_000,
                "{drawn} pixels drawn: the case tests nothing"
            );
            assert!(
                mad < 0.05,
                "{occluded:?}, {:?}: mean absolute difference {mad}",
                camera.has_distortion()
            );
            assert!(
                large * 2000 < drawn,
                "{large} channel values differ by more than 8 levels over {drawn} drawn pixels"
            );
        }
    }
}
