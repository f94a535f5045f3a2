// The mesh seen from the virtual camera: depth along the optical axis and the triangle id
// per pixel, through the same ideal pinhole as the CPU rasteriser (pixel centres at
// integers, near plane at 0.02).

struct Frame {
    camera_from_world: mat4x4<f32>,
    // fx, fy, cx, cy
    intrinsics: vec4<f32>,
    // width, height, near, unused
    size: vec4<f32>,
};

@group(0) @binding(0) var<uniform> frame: Frame;

struct Corner {
    @builtin(position) clip: vec4<f32>,
    @location(0) depth: f32,
    @location(1) @interpolate(flat) triangle: u32,
};

@vertex
fn corner(@location(0) position: vec3<f32>, @location(1) triangle: u32) -> Corner {
    let p = frame.camera_from_world * vec4<f32>(position, 1.0);
    let k = frame.intrinsics;
    let w = frame.size.x;
    let h = frame.size.y;
    // Pixel u = fx x / z + cx lies at framebuffer x = u + 0.5; reversed infinite depth.
    var out: Corner;
    out.clip = vec4<f32>(
        2.0 * (k.x * p.x + (k.z + 0.5) * p.z) / w - p.z,
        p.z - 2.0 * (k.y * p.y + (k.w + 0.5) * p.z) / h,
        frame.size.z,
        p.z,
    );
    out.depth = p.z;
    out.triangle = triangle;
    return out;
}

struct Surface {
    @location(0) depth: f32,
    @location(1) triangle: u32,
};

@fragment
fn surface(corner: Corner) -> Surface {
    var out: Surface;
    out.depth = corner.depth;
    out.triangle = corner.triangle;
    return out;
}
