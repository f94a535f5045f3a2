//! Overlay time of 10 moving, textured elements on a 640×480 frame (the target is
//! ≤ 2 ms on the CPU path): the synthetic scene's elements and five more, drawn along its
//! trajectory with the model's depth, median and p95 over 200 frames; the CPU path, or
//! the GPU path with `-- gpu`.
use std::time::Instant;

use remar_core::{
    element_texture::{self, TextureOptions},
    instructions::Instructions,
    roles::{DisplayBackend, Plugin, RenderedView},
    synthetic::{raster, SyntheticOptions, SyntheticSequence},
    DepthImage, GrayImage, RgbImage,
};
use remar_plugin_ui::{Executor, Options, Overlay};

fn main() -> Result<(), String> {
    let sequence = SyntheticSequence::new(SyntheticOptions::default())?;
    let scene = &sequence.scene;
    let mut elements = scene.instructions.elements.clone();
    for (i, extra) in scene.instructions.elements.clone().into_iter().enumerate() {
        let mut extra = extra;
        extra.id = format!("{}-copy", extra.id);
        extra.anchor.position[0] += 0.3 + 0.01 * i as f64;
        elements.push(extra);
    }
    for element in &mut elements {
        let (camera, _, _) = element_texture::texture_camera(element, 64);
        let (w, h) = (camera.width, camera.height);
        let view = RenderedView {
            image: RgbImage::filled(w, h, [120, 110, 100]),
            coverage: GrayImage::filled(w, h, 255),
            depth: DepthImage::filled(w, h, 1.0),
        };
        let options = TextureOptions {
            size_px: 64,
            ..TextureOptions::default()
        };
        element.texture = element_texture::cut(element, &view, &options).ok();
    }
    let instructions = Instructions::new(elements);
    // `cargo bench -p remar-plugin-ui -- gpu` times the GPU path instead.
    let executor = if std::env::args().any(|a| a == "gpu") {
        Executor::Gpu
    } else {
        Executor::Cpu
    };
    let mut overlay = Overlay::new(Options {
        executor,
        ..Options::default()
    })
    .map_err(|e| e.to_string())?;
    overlay
        .set_instructions(&instructions)
        .map_err(|e| e.to_string())?;
    let camera = sequence.camera;
    let poses = &sequence.world_from_camera;
    let frame = RgbImage::filled(camera.width, camera.height, [40, 40, 40]);
    let pinhole = raster::Pinhole::of(&camera);
    let mut times = Vec::new();
    for (i, world_from_camera) in poses.iter().take(200).enumerate() {
        let (depth, _) = raster::render_depth_and_ids(
            &scene.mesh.positions,
            &scene.mesh.triangles,
            &pinhole,
            &world_from_camera.inverse(),
        );
        let pose = remar_core::Se3::from_isometry(world_from_camera);
        let start = Instant::now();
        let out = overlay
            .draw_over_frame(&frame, &camera, &pose, i as f64 / 30.0, Some(&depth))
            .map_err(|e| e.to_string())?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box(out);
    }
    times.sort_by(f64::total_cmp);
    let at = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    println!(
        "overlay of {} elements on {}×{}, {}: median {:.2} ms, p95 {:.2} ms, max {:.2} ms ({} frames)",
        instructions.elements.len(),
        camera.width,
        camera.height,
        overlay.executor(),
        at(0.5),
        at(0.95),
        at(1.0),
        times.len()
    );
    Ok(())
}
