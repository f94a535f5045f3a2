//! The overlay on wgpu: the elements are placed on the CPU (draw.rs, a handful of
//! transforms), and a compute pass (overlay.wgsl) shades every covered pixel as draw.rs
//! does, so the two paths are one algorithm and are tested against each other.
use std::sync::mpsc;

use remar_core::{Camera, DepthImage, PluginError, RgbImage};
use wgpu::util::DeviceExt;

use crate::{
    draw::{Placed, Prepared, Rays},
    options::{Occluded, Options},
};
use remar_core::shapes::Region;

/// Why there is no GPU here.
#[derive(Debug, Clone)]
pub struct Unavailable(pub String);

pub struct Gpu {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    pub adapter_name: String,
    /// The adapter is a software rasteriser (Mesa's lavapipe), slower than the CPU path.
    pub software: bool,
    /// The texels of all elements and where each element's start, made once per
    /// instructions.
    texels: Option<(wgpu::Buffer, Vec<u32>)>,
    /// The ray table of the last distorting camera.
    rays: Option<(Camera, wgpu::Buffer)>,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    width: u32,
    height: u32,
    x0: u32,
    y0: u32,
    region_w: u32,
    region_h: u32,
    element_count: u32,
    flags: u32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    outline_px: f32,
    fill_opacity: f32,
    faint_opacity: f32,
    depth_ratio: f32,
    depth_tolerance: f32,
    focal: f32,
    pad: [f32; 2],
    outline_colour: [f32; 4],
    fill_colour: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuElement {
    origin: [f32; 4],
    x_axis: [f32; 4],
    y_axis: [f32; 4],
    normal: [f32; 4],
    bounds: [u32; 4],
    kind: u32,
    polygon_start: u32,
    polygon_count: u32,
    texture_start: u32,
    texture_w: u32,
    texture_h: u32,
    has_texture: u32,
    pad: u32,
    scale: f32,
    a: f32,
    b: f32,
    width: f32,
    height: f32,
    pad1: [f32; 3],
}

fn internal(what: &str, e: impl std::fmt::Display) -> PluginError {
    PluginError::internal(format!("overlay on the GPU: {what}: {e}"))
}

fn vec4(v: &remar_core::nalgebra::Vector3<f64>) -> [f32; 4] {
    [v.x as f32, v.y as f32, v.z as f32, 0.0]
}

impl Gpu {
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
        let (device, queue) = pollster::block_on(
            adapter.request_device(&wgpu::DeviceDescriptor {
                label: Some("overlay"),
                required_features: wgpu::Features::empty(),
                required_limits: wgpu::Limits {
                    max_storage_buffers_per_shader_stage: 6,
                    ..wgpu::Limits::downlevel_defaults()
                }
                .using_resolution(adapter.limits()),
                ..Default::default()
            }),
        )
        .map_err(|e| Unavailable(format!("adapter {adapter_name}: no device: {e}")))?;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("overlay.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("overlay.wgsl").into()),
        });
        let entry = |binding, ty| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let read = wgpu::BufferBindingType::Storage { read_only: true };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("overlay"),
            entries: &[
                entry(0, wgpu::BufferBindingType::Uniform),
                entry(1, read),
                entry(2, read),
                entry(3, read),
                entry(4, read),
                entry(5, read),
                entry(6, wgpu::BufferBindingType::Storage { read_only: false }),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("overlay"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("overlay"),
            layout: Some(&pipeline_layout),
            module: &module,
            entry_point: Some("overlay"),
            compilation_options: Default::default(),
            cache: None,
        });
        Ok(Gpu {
            device,
            queue,
            pipeline,
            layout,
            adapter_name,
            software,
            texels: None,
            rays: None,
        })
    }

    /// Forgets the texels of earlier instructions.
    pub fn set_elements(&mut self) {
        self.texels = None;
    }

    fn storage(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        // A binding may not be empty.
        let padded;
        let contents = if bytes.len() < 16 {
            padded = [bytes, &[0u8; 16][..16 - bytes.len()]].concat();
            &padded[..]
        } else {
            bytes
        };
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage: wgpu::BufferUsages::STORAGE,
            })
    }

    /// Draws the placed elements into `out`, as draw::draw does on the CPU.
    pub fn draw(
        &mut self,
        out: &mut RgbImage,
        elements: &[Prepared],
        placed: &[Placed],
        options: &Options,
        camera: &Camera,
        rays: &mut Rays,
        depth: Option<&DepthImage>,
    ) -> Result<(), PluginError> {
        let (Some(y0), Some(y1), Some(x0), Some(x1)) = (
            placed.iter().map(|p| p.bounds[1]).min(),
            placed.iter().map(|p| p.bounds[3]).max(),
            placed.iter().map(|p| p.bounds[0]).min(),
            placed.iter().map(|p| p.bounds[2]).max(),
        ) else {
            return Ok(());
        };
        if self.texels.is_none() {
            let mut all = Vec::new();
            let mut starts = Vec::with_capacity(elements.len());
            for element in elements {
                starts.push(all.len() as u32);
                if let Some(texels) = &element.texels {
                    all.extend(texels.rgba.iter().map(|t| u32::from_le_bytes(*t)));
                }
            }
            let buffer = self.storage("texels", bytemuck::cast_slice(&all));
            self.texels = Some((buffer, starts));
        }
        if camera.has_distortion() && self.rays.as_ref().map(|(c, _)| c) != Some(camera) {
            rays.prepare(camera);
            let buffer = self.storage("rays", bytemuck::cast_slice(&rays.table));
            self.rays = Some((*camera, buffer));
        }
        let Some((texel_buffer, starts)) = self.texels.as_ref() else {
            return Ok(());
        };
        let mut polygons: Vec<[f32; 2]> = Vec::new();
        let gpu_elements: Vec<GpuElement> = placed
            .iter()
            .map(|p| {
                let e = &p.prepared.element;
                let (kind, a, b, start, count) = match &p.prepared.region {
                    Region::Ellipse { a, b } => (0, *a, *b, 0, 0),
                    Region::Box { a, b } => (1, *a, *b, 0, 0),
                    Region::Polygon(points) => {
                        let start = polygons.len() as u32;
                        polygons.extend(points.iter().map(|q| [q[0] as f32, q[1] as f32]));
                        (2, 0.0, 0.0, start, points.len() as u32)
                    }
                };
                let (tw, th) = p
                    .prepared
                    .texels
                    .as_ref()
                    .map_or((0, 0), |t| (t.width, t.height));
                GpuElement {
                    origin: vec4(&p.origin),
                    x_axis: vec4(&p.x_axis),
                    y_axis: vec4(&p.y_axis),
                    normal: vec4(&p.normal),
                    bounds: p.bounds,
                    kind,
                    polygon_start: start,
                    polygon_count: count,
                    texture_start: starts.get(p.index).copied().unwrap_or(0),
                    texture_w: tw,
                    texture_h: th,
                    has_texture: u32::from(p.prepared.texels.is_some()),
                    pad: 0,
                    scale: p.scale as f32,
                    a: a as f32,
                    b: b as f32,
                    width: e.width as f32,
                    height: e.height as f32,
                    pad1: [0.0; 3],
                }
            })
            .collect();
        let (fx, fy, cx, cy) = camera.intrinsics();
        let colour = |c: [u8; 3]| [f32::from(c[0]), f32::from(c[1]), f32::from(c[2]), 0.0];
        let distorting = camera.has_distortion();
        let params = Params {
            width: camera.width,
            height: camera.height,
            x0,
            y0,
            region_w: x1 - x0,
            region_h: y1 - y0,
            element_count: gpu_elements.len() as u32,
            flags: u32::from(depth.is_some())
                | (u32::from(distorting) << 1)
                | (u32::from(options.occluded == Occluded::Hide) << 2),
            fx: fx as f32,
            fy: fy as f32,
            cx: cx as f32,
            cy: cy as f32,
            outline_px: options.outline_px as f32,
            fill_opacity: options.fill_opacity as f32,
            faint_opacity: options.faint_opacity as f32,
            depth_ratio: options.depth_tolerance_ratio as f32,
            depth_tolerance: options.depth_tolerance as f32,
            focal: fx.min(fy) as f32,
            pad: [0.0; 2],
            outline_colour: colour(options.outline_colour),
            fill_colour: colour(options.fill_colour),
        };
        let uniform = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("params"),
                contents: bytemuck::bytes_of(&params),
                usage: wgpu::BufferUsages::UNIFORM,
            });
        let element_buffer = self.storage("elements", bytemuck::cast_slice(&gpu_elements));
        let polygon_buffer = self.storage("polygons", bytemuck::cast_slice(&polygons));
        let depth_buffer = match depth {
            Some(d) => self.storage("depth", bytemuck::cast_slice(d.data())),
            None => self.storage("depth", &[]),
        };
        let no_rays;
        let ray_buffer = match (&self.rays, distorting) {
            (Some((_, buffer)), true) => buffer,
            _ => {
                no_rays = self.storage("rays", &[]);
                &no_rays
            }
        };
        let packed: Vec<u32> = out
            .data()
            .iter()
            .map(|p| u32::from(p[0]) | (u32::from(p[1]) << 8) | (u32::from(p[2]) << 16))
            .collect();
        let bytes = (packed.len() * 4) as u64;
        let image = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("image"),
                contents: bytemuck::cast_slice(&packed),
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            });
        let readback = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("overlay"),
            layout: &self.layout,
            entries: &[
                (0, &uniform),
                (1, &element_buffer),
                (2, &polygon_buffer),
                (3, texel_buffer),
                (4, ray_buffer),
                (5, &depth_buffer),
                (6, &image),
            ]
            .map(|(binding, buffer)| wgpu::BindGroupEntry {
                binding,
                resource: buffer.as_entire_binding(),
            }),
        });
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor::default());
        {
            let mut pass = encoder.begin_compute_pass(&Default::default());
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &group, &[]);
            pass.dispatch_workgroups((x1 - x0).div_ceil(8), (y1 - y0).div_ceil(8), 1);
        }
        encoder.copy_buffer_to_buffer(&image, 0, &readback, 0, bytes);
        self.queue.submit([encoder.finish()]);
        let (sender, receiver) = mpsc::channel();
        readback.map_async(wgpu::MapMode::Read, .., move |result| {
            let _ = sender.send(result);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| internal("waiting for the frame", e))?;
        receiver
            .recv()
            .map_err(|e| internal("reading back", e))?
            .map_err(|e| internal("reading back", e))?;
        let mapped = readback
            .get_mapped_range(..)
            .map_err(|e| internal("mapping the result", e))?;
        let drawn: &[u32] = bytemuck::cast_slice(&mapped);
        for (pixel, c) in out.data_mut().iter_mut().zip(drawn) {
            *pixel = [
                (*c & 255) as u8,
                ((*c >> 8) & 255) as u8,
                ((*c >> 16) & 255) as u8,
            ];
        }
        Ok(())
    }
}
