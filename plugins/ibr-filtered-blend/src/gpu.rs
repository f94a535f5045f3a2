//! The GPU executor on wgpu: a render pass draws the mesh's depth and triangle ids into the
//! virtual view; a compute pass (shade.wgsl) runs the per-pixel algorithm of cpu.rs over
//! views held in texture arrays (colour mip chains from mip.rs, depth maps from scene.rs).
//! Input views of one size only; otherwise the plugin uses the CPU executor. Lens
//! distortion: input views are projected with it in the shader; the virtual view's
//! undistorted rays come from a table made on the CPU once per camera.
use std::sync::{mpsc, Mutex};

use remar_core::{
    nalgebra::{Isometry3, Matrix4},
    roles::RenderedView,
    Camera, CameraModel, DepthImage, GrayImage, PluginError, RgbImage,
};
use wgpu::util::DeviceExt;

use crate::{
    options::{Footprint, Mode, Options},
    scene::Scene,
};

/// Why the GPU executor cannot run here or on this scene.
#[derive(Debug, Clone)]
pub struct Unavailable(pub String);

/// The device and the two pipelines.
pub struct Gpu {
    device: wgpu::Device,
    queue: wgpu::Queue,
    surface_pipeline: wgpu::RenderPipeline,
    surface_layout: wgpu::BindGroupLayout,
    shade_pipeline: wgpu::ComputePipeline,
    shade_layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    /// The ray table of the last camera rendered (cameras rarely change between frames).
    rays: Mutex<Option<(Camera, wgpu::TextureView)>>,
    pub adapter_name: String,
    /// The adapter is a software rasteriser (Mesa's lavapipe), slower than the CPU path.
    pub software: bool,
}

/// The scene as the GPU holds it.
pub struct GpuScene {
    vertices: wgpu::Buffer,
    vertex_count: u32,
    edge_lengths: wgpu::Buffer,
    views: wgpu::Buffer,
    view_depths: wgpu::TextureView,
    view_images: wgpu::TextureView,
    view_size: [u32; 2],
    mip_levels: u32,
}

const NEAR: f32 = 0.02;

fn internal(what: &str) -> impl Fn(String) -> PluginError + '_ {
    move |e| PluginError::internal(format!("GPU executor: {what}: {e}"))
}

/// A 2D texture (array when `layers` > 1) with `levels` mip levels.
fn texture(
    device: &wgpu::Device,
    label: &str,
    [width, height, layers, levels]: [u32; 4],
    format: wgpu::TextureFormat,
    usage: wgpu::TextureUsages,
) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: layers,
        },
        mip_level_count: levels,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &[],
    })
}

/// Writes one `width`×`height` image of `bytes_per_texel` texels into a layer and level.
fn write_layer(
    queue: &wgpu::Queue,
    texture: &wgpu::Texture,
    (layer, level): (u32, u32),
    [width, height, bytes_per_texel]: [u32; 3],
    data: &[u8],
) {
    queue.write_texture(
        wgpu::TexelCopyTextureInfo {
            texture,
            mip_level: level,
            origin: wgpu::Origin3d {
                x: 0,
                y: 0,
                z: layer,
            },
            aspect: wgpu::TextureAspect::All,
        },
        data,
        wgpu::TexelCopyBufferLayout {
            offset: 0,
            bytes_per_row: Some(bytes_per_texel * width),
            rows_per_image: Some(height),
        },
        wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        },
    );
}

impl Gpu {
    /// Opens the first adapter wgpu finds (`WGPU_BACKEND` and `WGPU_ADAPTER_NAME` choose).
    pub fn new() -> Result<Gpu, Unavailable> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            ..Default::default()
        }))
        .map_err(|e| Unavailable(format!("no GPU adapter: {e}")))?;
        let adapter_name = adapter.get_info().name;
        let software = adapter.get_info().device_type == wgpu::DeviceType::Cpu;
        // The surface pass writes depth to an R32Float colour target, which some adapters
        // (OpenGL ES ones, when no Vulkan driver is installed) cannot render to; such an
        // adapter is as good as none, rather than a validation panic later.
        let depth_target = adapter.get_texture_format_features(wgpu::TextureFormat::R32Float);
        if !depth_target
            .allowed_usages
            .contains(wgpu::TextureUsages::RENDER_ATTACHMENT)
        {
            return Err(Unavailable(format!(
                "adapter {adapter_name} ({:?}) cannot render to R32Float, the surface pass's depth target",
                adapter.get_info().backend
            )));
        }
        let (device, queue) = pollster::block_on(
            adapter.request_device(&wgpu::DeviceDescriptor {
                label: Some("filtered-blend"),
                required_features: wgpu::Features::empty(),
                required_limits: wgpu::Limits {
                    max_storage_buffers_per_shader_stage: 8,
                    ..wgpu::Limits::downlevel_defaults()
                }
                .using_resolution(adapter.limits()),
                ..Default::default()
            }),
        )
        .map_err(|e| Unavailable(format!("adapter {adapter_name}: no device: {e}")))?;

        let surface_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("surface.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("surface.wgsl").into()),
        });
        let shade_module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("shade.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("shade.wgsl").into()),
        });
        let uniform = |binding, visibility| wgpu::BindGroupLayoutEntry {
            binding,
            visibility,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let storage = |binding, read_only| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let texture = |binding, sample_type, dimension| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Texture {
                sample_type,
                view_dimension: dimension,
                multisampled: false,
            },
            count: None,
        };
        let surface_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("surface"),
            entries: &[uniform(0, wgpu::ShaderStages::VERTEX)],
        });
        let unfilterable = wgpu::TextureSampleType::Float { filterable: false };
        let shade_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("shade"),
            entries: &[
                uniform(0, wgpu::ShaderStages::COMPUTE),
                texture(1, unfilterable, wgpu::TextureViewDimension::D2),
                texture(
                    2,
                    wgpu::TextureSampleType::Uint,
                    wgpu::TextureViewDimension::D2,
                ),
                storage(3, true),
                storage(4, true),
                storage(5, true),
                texture(6, unfilterable, wgpu::TextureViewDimension::D2Array),
                texture(
                    7,
                    wgpu::TextureSampleType::Float { filterable: true },
                    wgpu::TextureViewDimension::D2Array,
                ),
                wgpu::BindGroupLayoutEntry {
                    binding: 8,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
                storage(9, false),
                storage(10, false),
                texture(11, unfilterable, wgpu::TextureViewDimension::D2),
            ],
        });
        let surface_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("surface"),
                bind_group_layouts: &[Some(&surface_layout)],
                immediate_size: 0,
            });
        let shade_pipeline_layout =
            device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("shade"),
                bind_group_layouts: &[Some(&shade_layout)],
                immediate_size: 0,
            });
        let surface_pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("surface"),
            layout: Some(&surface_pipeline_layout),
            vertex: wgpu::VertexState {
                module: &surface_module,
                entry_point: Some("corner"),
                compilation_options: Default::default(),
                buffers: &[Some(wgpu::VertexBufferLayout {
                    array_stride: 16,
                    step_mode: wgpu::VertexStepMode::Vertex,
                    attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Uint32],
                })],
            },
            primitive: wgpu::PrimitiveState {
                cull_mode: None,
                ..Default::default()
            },
            depth_stencil: Some(wgpu::DepthStencilState {
                format: wgpu::TextureFormat::Depth32Float,
                depth_write_enabled: Some(true),
                depth_compare: Some(wgpu::CompareFunction::Greater),
                stencil: Default::default(),
                bias: Default::default(),
            }),
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &surface_module,
                entry_point: Some("surface"),
                compilation_options: Default::default(),
                targets: &[
                    Some(wgpu::TextureFormat::R32Float.into()),
                    Some(wgpu::TextureFormat::R32Uint.into()),
                ],
            }),
            multiview_mask: None,
            cache: None,
        });
        let shade_pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("shade"),
            layout: Some(&shade_pipeline_layout),
            module: &shade_module,
            entry_point: Some("shade"),
            compilation_options: Default::default(),
            cache: None,
        });
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("trilinear"),
            address_mode_u: wgpu::AddressMode::ClampToEdge,
            address_mode_v: wgpu::AddressMode::ClampToEdge,
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            mipmap_filter: wgpu::MipmapFilterMode::Linear,
            ..Default::default()
        });
        Ok(Gpu {
            device,
            queue,
            surface_pipeline,
            surface_layout,
            shade_pipeline,
            shade_layout,
            sampler,
            rays: Mutex::new(None),
            adapter_name,
            software,
        })
    }

    /// Why this scene cannot go to the GPU, if it cannot: its views share one texture array.
    pub fn unsupported(scene: &Scene) -> Option<String> {
        let first = scene.views.first()?;
        let size = (first.camera.width, first.camera.height);
        scene
            .views
            .iter()
            .find(|v| (v.camera.width, v.camera.height) != size)
            .map(|v| format!("keyframe {} differs in size from the first view", v.id))
    }

    /// The undistorted normalised ray of every pixel of `camera`, as a texture (NaN where
    /// the model cannot be inverted), made once per camera.
    fn rays_for(&self, camera: &Camera) -> Result<wgpu::TextureView, PluginError> {
        let mut cached = self
            .rays
            .lock()
            .map_err(|_| PluginError::internal("GPU executor: the ray table lock is poisoned"))?;
        if let Some((known, view)) = cached.as_ref() {
            if known == camera {
                return Ok(view.clone());
            }
        }
        let (w, h) = (camera.width, camera.height);
        let mut table: Vec<f32> = Vec::with_capacity((w * h * 2) as usize);
        for y in 0..h {
            for x in 0..w {
                let pixel = remar_core::nalgebra::Point2::new(f64::from(x), f64::from(y));
                match camera.pixel_to_normalised(&pixel) {
                    Some(n) => table.extend([n.x as f32, n.y as f32]),
                    None => table.extend([f32::NAN, f32::NAN]),
                }
            }
        }
        let texture = texture(
            &self.device,
            "rays",
            [w, h, 1, 1],
            wgpu::TextureFormat::Rg32Float,
            wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        );
        write_layer(
            &self.queue,
            &texture,
            (0, 0),
            [w, h, 8],
            bytemuck::cast_slice(&table),
        );
        let view = texture.create_view(&Default::default());
        *cached = Some((*camera, view.clone()));
        Ok(view)
    }

    /// Uploads the scene: vertices (one per triangle corner, with the triangle's id), the
    /// views' depth maps and mip chains.
    pub fn upload(&self, scene: &Scene) -> Result<GpuScene, PluginError> {
        let mut vertices: Vec<u8> = Vec::with_capacity(scene.triangles.len() * 48);
        for (id, t) in scene.triangles.iter().enumerate() {
            for &i in t {
                let p = scene.positions[i as usize];
                for c in p {
                    vertices.extend_from_slice(&c.to_le_bytes());
                }
                vertices.extend_from_slice(&(id as u32).to_le_bytes());
            }
        }
        let vertices_buffer = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("vertices"),
                contents: &vertices,
                usage: wgpu::BufferUsages::VERTEX,
            });
        let edges: Vec<f32> = scene.edge_lengths.iter().map(|e| *e as f32).collect();
        let edge_lengths = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("edge lengths"),
                contents: bytemuck::cast_slice(&edges),
                usage: wgpu::BufferUsages::STORAGE,
            });
        let mut views: Vec<f32> = Vec::with_capacity(scene.views.len() * 40);
        for view in &scene.views {
            let p = view.projection;
            for row in 0..3 {
                views.extend((0..4).map(|c| p[(row, c)] as f32));
            }
            views.extend([
                view.centre.x as f32,
                view.centre.y as f32,
                view.centre.z as f32,
                view.pinhole.fx as f32,
            ]);
            let rt = view.camera_from_world.to_homogeneous();
            for row in 0..3 {
                views.extend((0..4).map(|c| rt[(row, c)] as f32));
            }
            let (fx, fy, cx, cy) = view.camera.intrinsics();
            views.extend([fx, fy, cx, cy].map(|v| v as f32));
            let (distortion, more) = match view.camera.model {
                CameraModel::Pinhole(p) if view.distorted => {
                    ([p.k1, p.k2, p.p1, p.p2], [p.k3, 0.0, 1.0, 0.0])
                }
                CameraModel::Pinhole(_) => ([0.0; 4], [0.0; 4]),
                CameraModel::Fov(f) => ([0.0; 4], [0.0, f.omega, 2.0, 0.0]),
            };
            views.extend(distortion.map(|v| v as f32));
            views.extend(more.map(|v| v as f32));
        }
        let views_buffer = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("views"),
                contents: bytemuck::cast_slice(&views),
                usage: wgpu::BufferUsages::STORAGE,
            });
        let first = scene
            .views
            .first()
            .ok_or_else(|| PluginError::input("no views to upload"))?;
        let (w, h) = (first.camera.width, first.camera.height);
        let layers = scene.views.len() as u32;
        let mip_levels = first.mip.level_count() as u32;
        let upload = wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST;
        let depths = texture(
            &self.device,
            "view depths",
            [w, h, layers, 1],
            wgpu::TextureFormat::R32Float,
            upload,
        );
        let images = texture(
            &self.device,
            "view images",
            [w, h, layers, mip_levels],
            wgpu::TextureFormat::Rgba8Unorm,
            upload,
        );
        for (layer, view) in scene.views.iter().enumerate() {
            let layer = layer as u32;
            let depth_bytes = bytemuck::cast_slice(view.depth.data());
            write_layer(&self.queue, &depths, (layer, 0), [w, h, 4], depth_bytes);
            for (level, image) in view.mip.levels().iter().enumerate() {
                let rgba = bytemuck::cast_slice(image.texels());
                let size = [image.width(), image.height(), 4];
                write_layer(&self.queue, &images, (layer, level as u32), size, rgba);
            }
        }
        let array = |texture: &wgpu::Texture| {
            texture.create_view(&wgpu::TextureViewDescriptor {
                dimension: Some(wgpu::TextureViewDimension::D2Array),
                ..Default::default()
            })
        };
        Ok(GpuScene {
            vertices: vertices_buffer,
            vertex_count: (scene.triangles.len() * 3) as u32,
            edge_lengths,
            views: views_buffer,
            view_depths: array(&depths),
            view_images: array(&images),
            view_size: [w, h],
            mip_levels,
        })
    }

    /// Renders one view; `candidates` are the scene's view indices to test, best first.
    pub fn render(
        &self,
        scene: &GpuScene,
        options: &Options,
        camera: &Camera,
        world_from_camera: &Isometry3<f64>,
        candidates: &[usize],
    ) -> Result<RenderedView, PluginError> {
        let (w, h) = (camera.width, camera.height);
        let (fx, fy, cx, cy) = camera.intrinsics();
        let to_f32 = |m: Matrix4<f64>| -> Vec<f32> { m.iter().map(|v| *v as f32).collect() };
        let mut surface_uniform = to_f32(world_from_camera.inverse().to_homogeneous());
        surface_uniform.extend([
            fx as f32, fy as f32, cx as f32, cy as f32, w as f32, h as f32, NEAR, 0.0,
        ]);
        let surface_buffer = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("surface frame"),
                contents: bytemuck::cast_slice(&surface_uniform),
                usage: wgpu::BufferUsages::UNIFORM,
            });
        let target = |format, usage| {
            texture(&self.device, "frame target", [w, h, 1, 1], format, usage)
                .create_view(&Default::default())
        };
        let attachment =
            wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING;
        let depth_view = target(wgpu::TextureFormat::R32Float, attachment);
        let id_view = target(wgpu::TextureFormat::R32Uint, attachment);
        let z_buffer = target(
            wgpu::TextureFormat::Depth32Float,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        );
        let surface_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("surface"),
            layout: &self.surface_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: surface_buffer.as_entire_binding(),
            }],
        });

        let mode = match options.mode {
            Mode::Nearest => 0u32,
            Mode::Linear => 1,
            Mode::Filtered => 2,
        };
        let footprint = match options.footprint {
            Footprint::Isotropic => 0u32,
            Footprint::Anisotropic => 1,
        };
        let mut frame: Vec<u8> = Vec::with_capacity(176);
        for v in to_f32(world_from_camera.to_homogeneous()) {
            frame.extend_from_slice(&v.to_le_bytes());
        }
        let floats = |frame: &mut Vec<u8>, values: [f64; 4]| {
            for v in values {
                frame.extend_from_slice(&(v as f32).to_le_bytes());
            }
        };
        let uints = |frame: &mut Vec<u8>, values: [u32; 4]| {
            for v in values {
                frame.extend_from_slice(&v.to_le_bytes());
            }
        };
        floats(&mut frame, [fx, fy, cx, cy]);
        uints(&mut frame, [w, h, scene.view_size[0], scene.view_size[1]]);
        floats(
            &mut frame,
            [
                options.resolution_weight,
                options.weight_epsilon_rad,
                options.depth_uncertainty_ratio,
                options.depth_uncertainty,
            ],
        );
        floats(
            &mut frame,
            [
                options.edge_uncertainty,
                options.visibility_tolerance,
                options.border_fade_px,
                f64::from(scene.mip_levels - 1),
            ],
        );
        uints(
            &mut frame,
            [
                options.blended_views() as u32,
                candidates.len() as u32,
                mode,
                footprint,
            ],
        );
        uints(&mut frame, [options.max_taps as u32, 0, 0, 0]);
        let frame_buffer = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("shade frame"),
                contents: &frame,
                usage: wgpu::BufferUsages::UNIFORM,
            });
        let mut candidate_list: Vec<u32> = candidates.iter().map(|c| *c as u32).collect();
        if candidate_list.is_empty() {
            candidate_list.push(0);
        }
        let candidate_buffer = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("candidates"),
                contents: bytemuck::cast_slice(&candidate_list),
                usage: wgpu::BufferUsages::STORAGE,
            });
        let pixels = u64::from(w) * u64::from(h);
        let output = |label| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: pixels * 4,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            })
        };
        let (colour_out, depth_out) = (output("colour"), output("depth"));
        let rays = self.rays_for(camera)?;
        let readback = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: pixels * 8,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let shade_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("shade"),
            layout: &self.shade_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: frame_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&depth_view),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::TextureView(&id_view),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: scene.edge_lengths.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: scene.views.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 5,
                    resource: candidate_buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 6,
                    resource: wgpu::BindingResource::TextureView(&scene.view_depths),
                },
                wgpu::BindGroupEntry {
                    binding: 7,
                    resource: wgpu::BindingResource::TextureView(&scene.view_images),
                },
                wgpu::BindGroupEntry {
                    binding: 8,
                    resource: wgpu::BindingResource::Sampler(&self.sampler),
                },
                wgpu::BindGroupEntry {
                    binding: 9,
                    resource: colour_out.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 10,
                    resource: depth_out.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 11,
                    resource: wgpu::BindingResource::TextureView(&rays),
                },
            ],
        });

        let mut encoder = self.device.create_command_encoder(&Default::default());
        {
            let clear = |value: f64| wgpu::Operations {
                load: wgpu::LoadOp::Clear(wgpu::Color {
                    r: value,
                    g: 0.0,
                    b: 0.0,
                    a: 0.0,
                }),
                store: wgpu::StoreOp::Store,
            };
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("surface"),
                color_attachments: &[
                    Some(wgpu::RenderPassColorAttachment {
                        view: &depth_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: clear(0.0),
                    }),
                    Some(wgpu::RenderPassColorAttachment {
                        view: &id_view,
                        depth_slice: None,
                        resolve_target: None,
                        ops: clear(0.0),
                    }),
                ],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &z_buffer,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(0.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.surface_pipeline);
            pass.set_bind_group(0, &surface_group, &[]);
            pass.set_vertex_buffer(0, scene.vertices.slice(..));
            pass.draw(0..scene.vertex_count, 0..1);
        }
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&self.shade_pipeline);
            pass.set_bind_group(0, &shade_group, &[]);
            pass.dispatch_workgroups(w.div_ceil(8), h.div_ceil(8), 1);
        }
        encoder.copy_buffer_to_buffer(&colour_out, 0, &readback, 0, pixels * 4);
        encoder.copy_buffer_to_buffer(&depth_out, 0, &readback, pixels * 4, pixels * 4);
        self.queue.submit([encoder.finish()]);
        let (sender, receiver) = mpsc::channel();
        readback.map_async(wgpu::MapMode::Read, .., move |result| {
            let _ = sender.send(result);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| internal("waiting for the frame")(e.to_string()))?;
        receiver
            .recv()
            .map_err(|e| internal("reading back")(e.to_string()))?
            .map_err(|e| internal("reading back")(e.to_string()))?;
        let mapped = readback
            .get_mapped_range(..)
            .map_err(|e| internal("mapping the result")(e.to_string()))?;
        let (colours, depths) = mapped.split_at((pixels * 4) as usize);
        let colours: &[u32] = bytemuck::cast_slice(colours);
        let depths: &[f32] = bytemuck::cast_slice(depths);
        let image: Vec<[u8; 3]> = colours
            .iter()
            .map(|c| {
                [
                    (*c & 255) as u8,
                    ((*c >> 8) & 255) as u8,
                    ((*c >> 16) & 255) as u8,
                ]
            })
            .collect();
        let coverage: Vec<u8> = colours.iter().map(|c| (*c >> 24) as u8).collect();
        let depth = depths.to_vec();
        drop(mapped);
        readback.unmap();
        let size = |e: remar_core::image::ImageError| PluginError::internal(e.to_string());
        Ok(RenderedView {
            image: RgbImage::from_vec(w, h, image).map_err(size)?,
            coverage: GrayImage::from_vec(w, h, coverage).map_err(size)?,
            depth: DepthImage::from_vec(w, h, depth).map_err(size)?,
        })
    }
}
