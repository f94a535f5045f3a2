//! Display plugin `overlay`: draws the control elements, moving as their motion says, over a
//! video frame by the frame's tracked pose and camera model (the AR view the person on site
//! sees), or over a view of the model rendered by the IBR stage (the offline manual). Each
//! element is its textured shape with an outline; where the model's depth shows it behind
//! geometry it is hidden or drawn faint.
mod draw;
mod gpu;
mod options;

use remar_core::{
    abi::Describe,
    element_texture,
    instructions::Instructions,
    roles::{DisplayBackend, Plugin},
    Camera, DepthImage, PluginError, RgbImage, Se3,
};

pub use options::{Executor, Occluded, Options};

pub struct Overlay {
    options: Options,
    elements: Vec<draw::Prepared>,
    rays: draw::Rays,
    /// Opened on the first frame unless the CPU is asked for.
    gpu: Option<Result<gpu::Gpu, gpu::Unavailable>>,
    last_executor: String,
}

/// `REMAR_REQUIRE_GPU=1`: a missing adapter is an error, not a fall-back to the CPU.
fn gpu_required() -> bool {
    std::env::var("REMAR_REQUIRE_GPU").is_ok_and(|v| v == "1")
}

impl Describe for Overlay {
    const ID: &'static str = "overlay";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    /// A wgpu path beside the CPU one.
    const CAPABILITIES: &'static [&'static str] = &["gpu"];
}

impl Plugin for Overlay {
    type Config = Options;

    fn new(options: Options) -> Result<Self, PluginError> {
        options.validate().map_err(PluginError::config)?;
        Ok(Overlay {
            options,
            elements: Vec::new(),
            rays: draw::Rays::default(),
            gpu: None,
            last_executor: String::new(),
        })
    }
}

impl DisplayBackend for Overlay {
    fn set_instructions(&mut self, instructions: &Instructions) -> Result<(), PluginError> {
        instructions
            .validate("the instructions")
            .map_err(|e| PluginError::input(e.to_string()))?;
        let mut elements = Vec::with_capacity(instructions.elements.len());
        for element in &instructions.elements {
            let texels = element
                .texture
                .as_ref()
                .map(|t| element_texture::decode(element, t))
                .transpose()
                .map_err(|e| PluginError::input(e.to_string()))?;
            elements.push(draw::Prepared::new(element.clone(), texels));
        }
        self.elements = elements;
        if let Some(Ok(gpu)) = self.gpu.as_mut() {
            gpu.set_elements();
        }
        Ok(())
    }

    fn draw_over_frame(
        &mut self,
        image: &RgbImage,
        camera: &Camera,
        world_from_camera: &Se3,
        time_s: f64,
        depth: Option<&DepthImage>,
    ) -> Result<RgbImage, PluginError> {
        if (image.width(), image.height()) != (camera.width, camera.height) {
            return Err(PluginError::input(format!(
                "the frame is {}×{}, its camera {}×{}",
                image.width(),
                image.height(),
                camera.width,
                camera.height
            )));
        }
        if let Some(depth) = depth {
            if (depth.width(), depth.height()) != (camera.width, camera.height) {
                return Err(PluginError::input(format!(
                    "the depth image is {}×{}, the camera {}×{}",
                    depth.width(),
                    depth.height(),
                    camera.width,
                    camera.height
                )));
            }
        }
        camera
            .validate()
            .map_err(|e| PluginError::input(format!("the frame's camera: {e}")))?;
        if !world_from_camera.is_valid() {
            return Err(PluginError::input(format!(
                "world_from_camera is not a finite rigid pose: {world_from_camera:?}"
            )));
        }
        if !time_s.is_finite() {
            return Err(PluginError::input(format!(
                "time_s = {time_s} is not a finite number of seconds"
            )));
        }
        let mut out = image.clone();
        let placed = draw::place_all(
            &self.elements,
            &self.options,
            camera,
            &world_from_camera.to_isometry().inverse(),
            time_s,
        );
        if self.options.executor != Executor::Cpu {
            let gpu = self.gpu.get_or_insert_with(gpu::Gpu::new);
            match gpu {
                Ok(gpu) if gpu.software && self.options.executor == Executor::Auto => {
                    self.last_executor = format!(
                        "cpu ({} is a software rasteriser, slower than the CPU path)",
                        gpu.adapter_name
                    );
                }
                Ok(gpu) => {
                    self.last_executor = format!("gpu ({})", gpu.adapter_name);
                    gpu.draw(
                        &mut out,
                        &self.elements,
                        &placed,
                        &self.options,
                        camera,
                        &mut self.rays,
                        depth,
                    )?;
                    return Ok(out);
                }
                Err(gpu::Unavailable(reason))
                    if self.options.executor == Executor::Gpu || gpu_required() =>
                {
                    return Err(PluginError::internal(format!(
                        "the GPU path is required (executor = \"gpu\" or REMAR_REQUIRE_GPU=1) but {reason}"
                    )));
                }
                Err(gpu::Unavailable(reason)) => self.last_executor = format!("cpu ({reason})"),
            }
        } else {
            self.last_executor = "cpu (executor = \"cpu\")".into();
        }
        draw::draw(
            &mut out,
            &placed,
            &self.options,
            camera,
            &mut self.rays,
            depth,
        );
        Ok(out)
    }

    /// `gpu (ADAPTER)` or `cpu (why)` for the last frame drawn.
    fn executor(&self) -> String {
        self.last_executor.clone()
    }
}

remar_core::export_plugin!(Display, Overlay);

#[cfg(test)]
mod tests;
