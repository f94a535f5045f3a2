//! IBR plugin `filtered-blend`: textures the reconstructed mesh from the keyframes by
//! projective texturing. In `filtered` mode each view is low-pass filtered just enough that
//! the geometry's depth uncertainty moves its sample by at most half a texel (Eisemann,
//! Sellent & Magnor 2007), which removes ghosting and stays sharp near the input views;
//! `linear` and `nearest` modes are the baselines it is compared against. Views are chosen
//! and weighted per pixel as in unstructured lumigraph rendering (Buehler et al. 2001) and
//! tested for visibility against depth maps of the mesh.
mod bake;
mod candidates;
mod cpu;
mod gpu;
mod mip;
mod options;
mod scene;
mod weights;

use remar_core::{
    abi::Describe,
    roles::{IbrBackend, Plugin, RenderedView},
    Camera, Keyframe, Mesh, PluginError, Se3, TexturedMesh,
};

pub use mip::MipChain;
pub use options::{Executor, Footprint, Mode, Options};

pub struct FilteredBlend {
    options: Options,
    scene: Option<scene::Scene>,
    /// Opened on the first scene unless the CPU executor is asked for.
    gpu: Option<Result<gpu::Gpu, gpu::Unavailable>>,
    gpu_scene: Option<gpu::GpuScene>,
    /// Which executor rendered last, and why the GPU did not where it did not.
    last_executor: String,
}

/// `REMAR_REQUIRE_GPU=1`: a missing adapter is an error, not a fall-back to the CPU.
fn gpu_required() -> bool {
    std::env::var("REMAR_REQUIRE_GPU").is_ok_and(|v| v == "1")
}

impl FilteredBlend {
    /// Uploads the scene to the GPU where the options and the scene allow.
    fn prepare_gpu(&mut self) -> Result<(), PluginError> {
        self.gpu_scene = None;
        let Some(scene) = self.scene.as_ref() else {
            return Ok(());
        };
        if self.options.executor == Executor::Cpu {
            return Ok(());
        }
        let gpu = self.gpu.get_or_insert_with(gpu::Gpu::new);
        let must = self.options.executor == Executor::Gpu;
        match gpu {
            Ok(gpu) if gpu.software && self.options.executor == Executor::Auto && !gpu_required() => {
                Ok(())
            }
            Ok(gpu) => match gpu::Gpu::unsupported(scene) {
                Some(reason) if must => Err(PluginError::input(format!(
                    "executor = \"gpu\" cannot render this scene: {reason}"
                ))),
                Some(_) => Ok(()),
                None => {
                    self.gpu_scene = Some(gpu.upload(scene)?);
                    Ok(())
                }
            },
            Err(gpu::Unavailable(reason)) if must || gpu_required() => Err(PluginError::internal(format!(
                "the GPU executor is required (executor = \"gpu\" or REMAR_REQUIRE_GPU=1) but {reason}"
            ))),
            Err(_) => Ok(()),
        }
    }
}

impl Describe for FilteredBlend {
    const ID: &'static str = "filtered-blend";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    /// A wgpu executor beside the CPU reference, and the baked model.
    const CAPABILITIES: &'static [&'static str] = &["gpu", "bake"];
}

impl Plugin for FilteredBlend {
    type Config = Options;

    fn new(options: Options) -> Result<Self, PluginError> {
        options.validate()?;
        Ok(FilteredBlend {
            options,
            scene: None,
            gpu: None,
            gpu_scene: None,
            last_executor: String::new(),
        })
    }
}

impl IbrBackend for FilteredBlend {
    fn set_scene(&mut self, mesh: &Mesh, views: &[Keyframe]) -> Result<(), PluginError> {
        self.scene = Some(scene::Scene::new(mesh, views)?);
        self.prepare_gpu()
    }

    fn update(&mut self, mesh: &Mesh, views: &[Keyframe]) -> Result<(), PluginError> {
        match self.scene.as_mut() {
            Some(scene) => {
                scene.update(mesh, views)?;
                self.prepare_gpu()
            }
            None => self.set_scene(mesh, views),
        }
    }

    fn render(
        &mut self,
        camera: &Camera,
        world_from_camera: &Se3,
    ) -> Result<RenderedView, PluginError> {
        let Some(scene) = self.scene.as_ref() else {
            return Err(PluginError::input(
                "render before set_scene: there is no mesh and no views yet",
            ));
        };
        camera
            .validate()
            .map_err(|e| PluginError::input(format!("the camera to render: {e}")))?;
        let pose = scene::checked_pose(world_from_camera, "the view to render")?;
        if let (Some(Ok(gpu)), Some(gpu_scene)) = (self.gpu.as_ref(), self.gpu_scene.as_ref()) {
            let candidates = cpu::candidate_views(scene, &self.options, &pose);
            self.last_executor = format!("gpu ({})", gpu.adapter_name);
            return gpu.render(gpu_scene, &self.options, camera, &pose, &candidates);
        } else {
            self.last_executor = match (&self.options.executor, &self.gpu) {
                (Executor::Cpu, _) => "cpu (executor = \"cpu\")".into(),
                (_, Some(Err(gpu::Unavailable(reason)))) => format!("cpu ({reason})"),
                (_, Some(Ok(gpu))) if gpu.software => format!(
                    "cpu ({} is a software rasteriser, slower than the CPU path)",
                    gpu.adapter_name
                ),
                _ => "cpu (the scene is not one the GPU executor renders)".into(),
            };
        }
        cpu::render(scene, &self.options, camera, &pose)
    }

    fn bake(&mut self) -> Result<TexturedMesh, PluginError> {
        let Some(scene) = self.scene.as_ref() else {
            return Err(PluginError::input(
                "bake before set_scene: there is no mesh and no views yet",
            ));
        };
        bake::bake(scene, &self.options)
    }

    /// `gpu (ADAPTER)` or `cpu` (with the reason the GPU was not used) for the last render.
    fn executor(&self) -> String {
        self.last_executor.clone()
    }
}

remar_core::export_plugin!(Ibr, FilteredBlend);
