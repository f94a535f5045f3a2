//! The scene the renderer textures: the mesh and the input views, each with its mip chain
//! and the depth map the mesh gives it (what it can see). `update` keeps the chains of views
//! it already has.
use std::collections::BTreeMap;

use remar_core::{
    abi_stable::std_types::RArc,
    nalgebra::{Isometry3, Matrix3, Matrix3x4, Point3, Vector3},
    synthetic::raster::{self, Pinhole},
    Camera, DepthImage, Keyframe, Mesh, PluginError, RgbImage, Se3,
};

use crate::mip::MipChain;

/// One input view, ready to sample.
pub struct View {
    pub id: u64,
    pub camera: Camera,
    pub camera_from_world: Isometry3<f64>,
    /// `K · camera_from_world` of the ideal pinhole: a world point to (u·z, v·z, z).
    pub projection: Matrix3x4<f64>,
    pub centre: Point3<f64>,
    /// The view's pinhole without distortion, for its depth map.
    pub pinhole: Pinhole,
    /// False for an ideal pinhole: its pixel is the pinhole projection.
    pub distorted: bool,
    pub depth: DepthImage,
    pub mip: MipChain,
    image: RArc<RgbImage>,
}

pub struct Scene {
    pub positions: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// Per triangle, the mean length of its edges (map units).
    pub edge_lengths: Vec<f64>,
    pub views: Vec<View>,
    /// Centre of the mesh's bounding box, where candidate views are ranked.
    pub centre: Point3<f64>,
}

/// The ideal pinhole's projection matrix `K [R | t]`.
pub fn projection_of(pinhole: &Pinhole, camera_from_world: &Isometry3<f64>) -> Matrix3x4<f64> {
    let k = Matrix3::new(
        pinhole.fx, 0.0, pinhole.cx, 0.0, pinhole.fy, pinhole.cy, 0.0, 0.0, 1.0,
    );
    let rt = camera_from_world.to_homogeneous();
    k * rt.fixed_view::<3, 4>(0, 0)
}

/// The pose as an isometry, refusing a non-finite or non-rotation one; `what` names it.
pub fn checked_pose(pose: &Se3, what: &str) -> Result<Isometry3<f64>, PluginError> {
    if !pose.is_valid() {
        return Err(PluginError::input(format!(
            "{what} has a pose that is not a finite rigid motion: rotation {:?}, translation {:?}",
            pose.rotation_xyzw, pose.translation
        )));
    }
    Ok(pose.to_isometry())
}

fn check_mesh(mesh: &Mesh) -> Result<(), PluginError> {
    if mesh.is_empty() {
        return Err(PluginError::input(
            "the mesh has no triangles: there is nothing to texture (did the reconstruction fail?)",
        ));
    }
    mesh.validate()
        .map_err(|e| PluginError::input(format!("the mesh is not usable: {e}")))
}

fn check_keyframe(keyframe: &Keyframe) -> Result<Isometry3<f64>, PluginError> {
    let what = format!("keyframe {}", keyframe.id);
    keyframe
        .camera
        .validate()
        .map_err(|e| PluginError::input(format!("{what}: camera: {e}")))?;
    let (cw, ch) = (keyframe.camera.width, keyframe.camera.height);
    let (iw, ih) = (keyframe.image.width(), keyframe.image.height());
    if (cw, ch) != (iw, ih) {
        return Err(PluginError::input(format!(
            "{what}: its image is {iw}×{ih} but its camera is {cw}×{ch}"
        )));
    }
    checked_pose(&keyframe.world_from_camera, &what)
}

impl Scene {
    pub fn new(mesh: &Mesh, keyframes: &[Keyframe]) -> Result<Scene, PluginError> {
        let mut scene = Scene {
            positions: Vec::new(),
            triangles: Vec::new(),
            edge_lengths: Vec::new(),
            views: Vec::new(),
            centre: Point3::origin(),
        };
        scene.update(mesh, keyframes)?;
        Ok(scene)
    }

    /// Replaces the mesh and the views; a view whose id and image are unchanged keeps its
    /// mip chain. Every depth map is rendered anew, since the mesh changed. On error the
    /// scene is left as it was.
    pub fn update(&mut self, mesh: &Mesh, keyframes: &[Keyframe]) -> Result<(), PluginError> {
        check_mesh(mesh)?;
        if keyframes.is_empty() {
            return Err(PluginError::input("no views to texture the mesh with"));
        }
        let poses = keyframes
            .iter()
            .map(check_keyframe)
            .collect::<Result<Vec<_>, _>>()?;
        let positions: Vec<[f32; 3]> = mesh.positions.to_vec();
        let triangles: Vec<[u32; 3]> = mesh.triangles.to_vec();
        let mut old: BTreeMap<u64, View> = self.views.drain(..).map(|v| (v.id, v)).collect();
        let views = keyframes
            .iter()
            .zip(poses)
            .map(|(keyframe, world_from_camera)| {
                let mip = match old.remove(&keyframe.id) {
                    Some(view) if std::ptr::eq(&*view.image, &*keyframe.image) => view.mip,
                    _ => MipChain::new(&keyframe.image),
                };
                let camera_from_world = world_from_camera.inverse();
                let pinhole = Pinhole::of(&keyframe.camera);
                let (depth, _) = raster::render_depth_and_ids(
                    &positions,
                    &triangles,
                    &pinhole,
                    &camera_from_world,
                );
                View {
                    id: keyframe.id,
                    camera: keyframe.camera,
                    camera_from_world,
                    projection: projection_of(&pinhole, &camera_from_world),
                    centre: Point3::from(world_from_camera.translation.vector),
                    pinhole,
                    distorted: keyframe.camera.has_distortion(),
                    depth,
                    mip,
                    image: keyframe.image.clone(),
                }
            })
            .collect();
        let (mut low, mut high) = (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        );
        for p in &positions {
            let p = Vector3::from(p.map(f64::from));
            low = low.inf(&p);
            high = high.sup(&p);
        }
        self.centre = Point3::from((low + high) / 2.0);
        self.edge_lengths = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| Vector3::from(positions[i as usize].map(f64::from)));
                ((b - a).norm() + (c - b).norm() + (a - c).norm()) / 3.0
            })
            .collect();
        self.positions = positions;
        self.triangles = triangles;
        self.views = views;
        Ok(())
    }
}
