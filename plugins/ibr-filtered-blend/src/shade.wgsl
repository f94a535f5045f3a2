// Filtered blending per pixel: the same steps as cpu.rs (view choice after unstructured
// lumigraph rendering, depth-map visibility, the filter footprint of the projected depth
// uncertainty, weighted blend). Every input view the same size; lens distortion as core's
// camera models (radial-tangential, FOV): the virtual view's rays come from a table the CPU
// fills, input views are projected with their distortion.

struct Frame {
    world_from_camera: mat4x4<f32>,
    // fx, fy, cx, cy of the virtual camera
    intrinsics: vec4<f32>,
    // width, height of the output; width, height of the input views
    size: vec4<u32>,
    // resolution_weight, weight_epsilon_rad, depth_uncertainty_ratio, depth_uncertainty
    weights: vec4<f32>,
    // edge_uncertainty, visibility_tolerance, border_fade_px, mip levels - 1
    more: vec4<f32>,
    // blended views (k), candidate count, mode (0 nearest, 1 linear, 2 filtered), footprint
    // (0 isotropic, 1 anisotropic)
    counts: vec4<u32>,
    // max_taps, unused ×3
    taps: vec4<u32>,
};

struct View {
    // K [R | t] of the ideal pinhole, rows
    p0: vec4<f32>,
    p1: vec4<f32>,
    p2: vec4<f32>,
    // centre (xyz), fx
    centre: vec4<f32>,
    // [R | t] (camera_from_world), rows
    rt0: vec4<f32>,
    rt1: vec4<f32>,
    rt2: vec4<f32>,
    // fx, fy, cx, cy
    intrinsics: vec4<f32>,
    // k1, k2, p1, p2
    radial_tangential: vec4<f32>,
    // k3, omega, model (0 ideal, 1 radial-tangential, 2 FOV), unused
    more: vec4<f32>,
};

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var surface_depth: texture_2d<f32>;
@group(0) @binding(2) var surface_id: texture_2d<u32>;
@group(0) @binding(3) var<storage, read> edge_lengths: array<f32>;
@group(0) @binding(4) var<storage, read> views: array<View>;
@group(0) @binding(5) var<storage, read> candidates: array<u32>;
@group(0) @binding(6) var view_depths: texture_2d_array<f32>;
@group(0) @binding(7) var view_images: texture_2d_array<f32>;
@group(0) @binding(8) var trilinear: sampler;
@group(0) @binding(9) var<storage, read_write> colour_out: array<u32>;
@group(0) @binding(10) var<storage, read_write> depth_out: array<f32>;
// Per output pixel, the undistorted normalised ray (x/z, y/z); NaN where there is none.
@group(0) @binding(11) var rays: texture_2d<f32>;

const MAX_CHOSEN: u32 = 9u;
const PI: f32 = 3.14159265358979;

fn project(v: View, p: vec3<f32>) -> vec3<f32> {
    let h = vec4<f32>(p, 1.0);
    return vec3<f32>(dot(v.p0, h), dot(v.p1, h), dot(v.p2, h));
}

// The distorted pixel of a world point, and its depth; z ≤ 0 where it is behind the view.
fn project_distorted(v: View, p: vec3<f32>) -> vec3<f32> {
    let h = vec4<f32>(p, 1.0);
    let q = vec3<f32>(dot(v.rt0, h), dot(v.rt1, h), dot(v.rt2, h));
    if (q.z <= 1e-12) {
        return vec3<f32>(0.0, 0.0, -1.0);
    }
    let n = q.xy / q.z;
    var d = n;
    let model = u32(v.more.z);
    if (model == 1u) {
        let k = v.radial_tangential;
        let r2 = dot(n, n);
        let radial = 1.0 + r2 * (k.x + r2 * (k.y + r2 * v.more.x));
        d = vec2<f32>(
            n.x * radial + 2.0 * k.z * n.x * n.y + k.w * (r2 + 2.0 * n.x * n.x),
            n.y * radial + k.z * (r2 + 2.0 * n.y * n.y) + 2.0 * k.w * n.x * n.y,
        );
    } else if (model == 2u) {
        let omega = v.more.y;
        let t2 = 2.0 * tan(omega / 2.0);
        let r_u = length(n);
        var factor = t2 / omega;
        if (r_u >= 1e-8) {
            factor = atan(t2 * r_u) / (omega * r_u);
        }
        d = n * factor;
    }
    let i = v.intrinsics;
    return vec3<f32>(i.x * d.x + i.z, i.y * d.y + i.w, q.z);
}

fn penalty(point: vec3<f32>, virtual_centre: vec3<f32>, view_centre: vec3<f32>) -> f32 {
    let to_virtual = virtual_centre - point;
    let to_view = view_centre - point;
    let dv = length(to_virtual);
    let di = length(to_view);
    if (dv <= 0.0 || di <= 0.0) {
        return 0.0;
    }
    let cosine = clamp(dot(to_virtual, to_view) / (dv * di), -1.0, 1.0);
    let alpha = frame.weights.x;
    return (1.0 - alpha) * acos(cosine) + alpha * max(di / dv - 1.0, 0.0);
}

fn sample_at(layer: u32, pixel: vec2<f32>, level: f32) -> vec3<f32> {
    let size = vec2<f32>(f32(frame.size.z), f32(frame.size.w));
    let uv = (pixel + vec2<f32>(0.5)) / size;
    let l = clamp(level, 0.0, frame.more.w);
    return textureSampleLevel(view_images, trilinear, uv, i32(layer), l).rgb * 255.0;
}

@compute @workgroup_size(8, 8)
fn shade(@builtin(global_invocation_id) id: vec3<u32>) {
    let width = frame.size.x;
    let height = frame.size.y;
    if (id.x >= width || id.y >= height) {
        return;
    }
    let out_index = id.y * width + id.x;
    colour_out[out_index] = 0u;
    depth_out[out_index] = 0.0;
    let n = textureLoad(rays, vec2<i32>(id.xy), 0).rg;
    if (n.x != n.x) {
        return;
    }
    let k = frame.intrinsics;
    let ideal_here = vec2<f32>(k.x * n.x + k.z, k.y * n.y + k.w);
    if (ideal_here.x < -0.5 || ideal_here.y < -0.5) {
        return;
    }
    let surface_texel = vec2<u32>(ideal_here + vec2<f32>(0.5));
    if (surface_texel.x >= width || surface_texel.y >= height) {
        return;
    }
    let depth = textureLoad(surface_depth, vec2<i32>(surface_texel), 0).r;
    if (depth <= 0.0) {
        return;
    }
    let triangle = textureLoad(surface_id, vec2<i32>(surface_texel), 0).r;
    let ray = vec3<f32>(n, 1.0);
    let in_camera = ray * depth;
    let range = length(in_camera);
    let world = (frame.world_from_camera * vec4<f32>(in_camera, 1.0)).xyz;
    let centre = frame.world_from_camera[3].xyz;
    let direction = (world - centre) / range;
    let uncertainty = frame.weights.z * range + frame.weights.w
        + frame.more.x * edge_lengths[triangle];

    // The k + 1 best views that see the point, best first (ties by view index).
    let keep = min(frame.counts.x + 1u, MAX_CHOSEN);
    var chosen_view: array<u32, 9>;
    var chosen_penalty: array<f32, 9>;
    var chosen_fade: array<f32, 9>;
    var chosen_pixel: array<vec2<f32>, 9>;
    var chosen_depth: array<f32, 9>;
    var count = 0u;
    let view_w = f32(frame.size.z);
    let view_h = f32(frame.size.w);
    for (var c = 0u; c < frame.counts.y; c++) {
        let index = candidates[c];
        let v = views[index];
        let q = project(v, world);
        let z = q.z;
        if (z <= 0.0) {
            continue;
        }
        let ideal = q.xy / z;
        if (ideal.x < -0.5 || ideal.y < -0.5) {
            continue;
        }
        let texel = vec2<u32>(ideal + vec2<f32>(0.5));
        if (texel.x >= frame.size.z || texel.y >= frame.size.w) {
            continue;
        }
        let seen = textureLoad(view_depths, vec2<i32>(texel), i32(index), 0).r;
        if (seen <= 0.0 || abs(z - seen) > frame.more.y * seen) {
            continue;
        }
        var pixel = ideal;
        if (u32(v.more.z) != 0u) {
            let distorted = project_distorted(v, world);
            if (distorted.z <= 0.0) {
                continue;
            }
            pixel = distorted.xy;
        }
        if (pixel.x < -0.5 || pixel.y < -0.5 || pixel.x >= view_w - 0.5 || pixel.y >= view_h - 0.5) {
            continue;
        }
        var fade = 1.0;
        if (frame.more.z > 0.0) {
            let inside = min(min(pixel.x + 0.5, pixel.y + 0.5), min(view_w - 0.5 - pixel.x, view_h - 0.5 - pixel.y));
            fade = clamp(inside / frame.more.z, 0.0, 1.0);
        }
        let p = penalty(world, centre, v.centre.xyz);
        // Insertion into the sorted list, dropping what falls off its end.
        var at = count;
        for (var j = 0u; j < count; j++) {
            if (p < chosen_penalty[j] || (p == chosen_penalty[j] && index < chosen_view[j])) {
                at = j;
                break;
            }
        }
        if (at >= keep) {
            continue;
        }
        var j = min(count, keep - 1u);
        while (j > at) {
            chosen_view[j] = chosen_view[j - 1u];
            chosen_penalty[j] = chosen_penalty[j - 1u];
            chosen_fade[j] = chosen_fade[j - 1u];
            chosen_pixel[j] = chosen_pixel[j - 1u];
            chosen_depth[j] = chosen_depth[j - 1u];
            j--;
        }
        chosen_view[at] = index;
        chosen_penalty[at] = p;
        chosen_fade[at] = fade;
        chosen_pixel[at] = pixel;
        chosen_depth[at] = z;
        count = min(count + 1u, keep);
    }
    if (count == 0u) {
        return;
    }
    let blended = frame.counts.x;
    var threshold = 1e30;
    if (count > blended) {
        threshold = chosen_penalty[blended];
    }
    var weights: array<f32, 9>;
    var total = 0.0;
    for (var i = 0u; i < min(count, blended); i++) {
        var falloff = 1.0;
        if (threshold < 1e30 && threshold > 0.0) {
            falloff = max(1.0 - chosen_penalty[i] / threshold, 0.0);
        }
        weights[i] = chosen_fade[i] * falloff / (chosen_penalty[i] + frame.weights.y);
        total += weights[i];
    }
    var used = min(count, blended);
    if (total <= 0.0) {
        weights[0] = 1.0;
        total = 1.0;
        used = 1u;
    }
    var sum = vec3<f32>(0.0);
    for (var i = 0u; i < used; i++) {
        let w = weights[i] / total;
        if (w <= 0.0) {
            continue;
        }
        let v = views[chosen_view[i]];
        let pixel = chosen_pixel[i];
        let footprint = (depth * v.centre.w) / (k.x * chosen_depth[i]);
        let minification = log2(max(footprint, 1.0));
        var colour: vec3<f32>;
        if (frame.counts.z != 2u) {
            colour = sample_at(chosen_view[i], pixel, minification);
        } else {
            let near_q = project_distorted(v, world - direction * uncertainty);
            let far_q = project_distorted(v, world + direction * uncertainty);
            if (near_q.z <= 0.0 || far_q.z <= 0.0) {
                colour = sample_at(chosen_view[i], pixel, minification);
            } else {
                let near = near_q.xy;
                let far = far_q.xy;
                let len = length(far - near);
                let texel = exp2(minification);
                var taps = 1u;
                if (frame.counts.w == 1u) {
                    taps = clamp(u32(ceil(2.0 * len / texel)), 1u, frame.taps.x);
                }
                if (taps == 1u) {
                    let level = max(minification, log2(max(2.0 * len, 1.0)));
                    colour = sample_at(chosen_view[i], pixel, level);
                } else {
                    let level = max(minification, log2(max(2.0 * len / f32(taps), 1.0)));
                    var acc = vec3<f32>(0.0);
                    for (var t = 0u; t < taps; t++) {
                        let s = (f32(t) + 0.5) / f32(taps);
                        acc += sample_at(chosen_view[i], near + (far - near) * s, level);
                    }
                    colour = acc / f32(taps);
                }
            }
        }
        sum += w * colour;
    }
    let rgb = vec3<u32>(clamp(round(sum), vec3<f32>(0.0), vec3<f32>(255.0)));
    colour_out[out_index] = rgb.x | (rgb.y << 8u) | (rgb.z << 16u) | (255u << 24u);
    depth_out[out_index] = depth;
}
