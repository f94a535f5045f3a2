//! IBR plugin `filtered-blend`: textures the reconstructed mesh from the keyframes by
//! projective texturing. In `filtered` mode each view is low-pass filtered just enough that
//! the geometry's depth uncertainty moves its sample by at most half a texel (Eisemann,
//! Sellent & Magnor 2007), which removes ghosting and stays sharp near the input views;
//! `linear` and `nearest` modes are the baselines it is compared against. Views are chosen
//! and weighted per pixel as in unstructured lumigraph rendering (Buehler et al. 2001) and
//! tested for visibility against depth maps of the mesh.
mod bake;
mod cpu;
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
pub use options::{Footprint, Mode, Options};

pub struct FilteredBlend {
    options: Options,
    scene: Option<scene::Scene>,
}

impl Describe for FilteredBlend {
    const ID: &'static str = "filtered-blend";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    const CAPABILITIES: &'static [&'static str] = &["bake"];
}

impl Plugin for FilteredBlend {
    type Config = Options;

    fn new(options: Options) -> Result<Self, PluginError> {
        options.validate()?;
        Ok(FilteredBlend {
            options,
            scene: None,
        })
    }
}

impl IbrBackend for FilteredBlend {
    fn set_scene(&mut self, mesh: &Mesh, views: &[Keyframe]) -> Result<(), PluginError> {
        self.scene = Some(scene::Scene::new(mesh, views)?);
        Ok(())
    }

    fn update(&mut self, mesh: &Mesh, views: &[Keyframe]) -> Result<(), PluginError> {
        match self.scene.as_mut() {
            Some(scene) => scene.update(mesh, views),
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
}

remar_core::export_plugin!(Ibr, FilteredBlend);
