// The overlay of draw.rs on the GPU: one invocation per pixel of the rows and columns the
// elements cover; each element (far to near) intersects the pixel's ray with its moved
// plane, and its outline, fill or texel is blended in, rounded to 8 bits after each element
// as the CPU does.

struct Params {
    width: u32,
    height: u32,
    x0: u32,
    y0: u32,
    region_w: u32,
    region_h: u32,
    element_count: u32,
    // bit 0: a depth image is given; bit 1: rays come from the table; bit 2: occluded
    // parts are hidden (else faint).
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
    pad0: f32,
    pad1: f32,
    outline_colour: vec4<f32>,
    fill_colour: vec4<f32>,
}

struct Element {
    origin: vec4<f32>,
    x_axis: vec4<f32>,
    y_axis: vec4<f32>,
    normal: vec4<f32>,
    bounds: vec4<u32>,
    // 0 ellipse, 1 box, 2 polygon.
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
    pad1: f32,
    pad2: f32,
    pad3: f32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> elements: array<Element>;
@group(0) @binding(2) var<storage, read> polygons: array<vec2<f32>>;
@group(0) @binding(3) var<storage, read> texels: array<u32>;
@group(0) @binding(4) var<storage, read> rays: array<vec2<f32>>;
@group(0) @binding(5) var<storage, read> depth: array<f32>;
@group(0) @binding(6) var<storage, read_write> image: array<u32>;

fn unpack(c: u32) -> vec4<f32> {
    return vec4<f32>(f32(c & 255u), f32((c >> 8u) & 255u), f32((c >> 16u) & 255u), f32(c >> 24u));
}

fn signed_distance(e: Element, x: f32, y: f32) -> f32 {
    if e.kind == 0u {
        let k = sqrt((x / e.a) * (x / e.a) + (y / e.b) * (y / e.b));
        if k < 1e-12 {
            return -min(e.a, e.b);
        }
        let gx = x / (e.a * e.a);
        let gy = y / (e.b * e.b);
        let gradient = sqrt(gx * gx + gy * gy) / k;
        return (k - 1.0) / gradient;
    }
    if e.kind == 1u {
        let dx = abs(x) - e.a;
        let dy = abs(y) - e.b;
        if dx > 0.0 || dy > 0.0 {
            return length(vec2<f32>(max(dx, 0.0), max(dy, 0.0)));
        }
        return max(dx, dy);
    }
    var nearest = 1e30;
    var inside = false;
    let n = e.polygon_count;
    for (var i = 0u; i < n; i++) {
        let a = polygons[e.polygon_start + i];
        let b = polygons[e.polygon_start + (i + 1u) % n];
        let edge = b - a;
        let length2 = dot(edge, edge);
        var t = 0.0;
        if length2 > 0.0 {
            t = clamp(dot(vec2<f32>(x, y) - a, edge) / length2, 0.0, 1.0);
        }
        nearest = min(nearest, length(vec2<f32>(x, y) - a - t * edge));
        if (a.y > y) != (b.y > y) && x < a.x + (y - a.y) / (b.y - a.y) * edge.x {
            inside = !inside;
        }
    }
    if inside {
        return -nearest;
    }
    return nearest;
}

fn texel(e: Element, x: i32, y: i32) -> vec4<f32> {
    return unpack(texels[e.texture_start + u32(y) * e.texture_w + u32(x)]);
}

// Bilinear, edges clamped, as Texels::sample.
fn sample_texture(e: Element, u: f32, v: f32) -> vec4<f32> {
    let w = i32(e.texture_w);
    let h = i32(e.texture_h);
    let x = clamp(u * f32(w) - 0.5, 0.0, f32(w - 1));
    let y = clamp(v * f32(h) - 0.5, 0.0, f32(h - 1));
    let x0 = i32(floor(x));
    let y0 = i32(floor(y));
    let x1 = min(x0 + 1, w - 1);
    let y1 = min(y0 + 1, h - 1);
    let fx = x - f32(x0);
    let fy = y - f32(y0);
    let top = texel(e, x0, y0) * (1.0 - fx) + texel(e, x1, y0) * fx;
    let bottom = texel(e, x0, y1) * (1.0 - fx) + texel(e, x1, y1) * fx;
    return top * (1.0 - fy) + bottom * fy;
}

@compute @workgroup_size(8, 8)
fn overlay(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x >= params.region_w || id.y >= params.region_h {
        return;
    }
    let x = params.x0 + id.x;
    let y = params.y0 + id.y;
    let index = y * params.width + x;
    var ray: vec3<f32>;
    if (params.flags & 2u) != 0u {
        let r = rays[index];
        if r.x != r.x {
            return;
        }
        ray = vec3<f32>(r, 1.0);
    } else {
        ray = vec3<f32>((f32(x) - params.cx) / params.fx, (f32(y) - params.cy) / params.fy, 1.0);
    }
    var model_depth = 0.0;
    if (params.flags & 1u) != 0u {
        model_depth = depth[index];
    }
    let packed = image[index];
    var pixel = unpack(packed).xyz;
    for (var i = 0u; i < params.element_count; i++) {
        let e = elements[i];
        if x < e.bounds.x || y < e.bounds.y || x >= e.bounds.z || y >= e.bounds.w {
            continue;
        }
        let facing = dot(e.normal.xyz, ray);
        if abs(facing) < 1e-12 {
            continue;
        }
        let along = dot(e.normal.xyz, e.origin.xyz) / facing;
        if along <= 0.0 {
            continue;
        }
        let hit = ray * along;
        let offset = hit - e.origin.xyz;
        let ex = dot(offset, e.x_axis.xyz) / e.scale;
        let ey = dot(offset, e.y_axis.xyz) / e.scale;
        let distance = signed_distance(e, ex, ey);
        let pixel_size = hit.z / (params.focal * e.scale);
        if distance > 0.5 * pixel_size {
            continue;
        }
        let edge = clamp(0.5 - distance / pixel_size, 0.0, 1.0);
        var colour: vec3<f32>;
        var alpha: f32;
        if -distance < params.outline_px * pixel_size {
            colour = params.outline_colour.xyz;
            alpha = edge;
        } else {
            let fill = params.fill_colour.xyz;
            colour = fill;
            if e.has_texture != 0u {
                let t = sample_texture(e, ex / e.width + 0.5, 0.5 - ey / e.height);
                let a = t.w / 255.0;
                colour = t.xyz * a + fill * (1.0 - a);
            }
            alpha = params.fill_opacity * edge;
        }
        if model_depth > 0.0
            && hit.z > model_depth * (1.0 + params.depth_ratio) + params.depth_tolerance {
            if (params.flags & 4u) != 0u {
                continue;
            }
            alpha = alpha * params.faint_opacity;
        }
        if alpha > 0.0 {
            pixel = clamp(floor(pixel * (1.0 - alpha) + colour * alpha + 0.5), vec3<f32>(0.0), vec3<f32>(255.0));
        }
    }
    image[index] = u32(pixel.x) | (u32(pixel.y) << 8u) | (u32(pixel.z) << 16u) | (packed & 0xff000000u);
}
