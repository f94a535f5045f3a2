//! A deterministic CPU rasteriser: perspective-correct textured triangles, z-buffer,
//! bilinear texture sampling, near-plane clipping. Renders colour and depth through an
//! ideal pinhole.
use nalgebra::{Isometry3, Point3, Vector3};
use rayon::prelude::*;

use crate::image::{DepthImage, RgbImage};

/// One triangle of a textured scene: vertex indices, per-corner texture coordinates (in
/// texture repeats), the texture, and a shade factor from its orientation.
#[derive(Clone, Debug)]
pub struct SceneTriangle {
    pub vertices: [u32; 3],
    pub uvs: [[f64; 2]; 3],
    pub texture: u16,
    pub shade: f64,
}

#[derive(Clone, Debug, Default)]
pub struct TexturedScene {
    pub vertices: Vec<[f64; 3]>,
    pub triangles: Vec<SceneTriangle>,
    pub textures: Vec<RgbImage>,
}

impl TexturedScene {
    /// A plain mesh in one grey: for its depth images (what it hides), not its looks.
    pub fn untextured(mesh: &crate::mesh::Mesh) -> Self {
        TexturedScene {
            vertices: mesh.positions.iter().map(|p| p.map(f64::from)).collect(),
            triangles: mesh
                .triangles
                .iter()
                .map(|t| SceneTriangle {
                    vertices: *t,
                    uvs: [[0.0; 2]; 3],
                    texture: 0,
                    shade: 1.0,
                })
                .collect(),
            textures: vec![RgbImage::filled(1, 1, [128, 128, 128])],
        }
    }
}

/// An ideal pinhole in pixels, pixel centres at integers.
#[derive(Clone, Copy, Debug)]
pub struct Pinhole {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Pinhole {
    /// The ideal pinhole with a camera's intrinsics and size (its distortion left out).
    pub fn of(camera: &crate::camera::Camera) -> Pinhole {
        let (fx, fy, cx, cy) = camera.intrinsics();
        Pinhole {
            width: camera.width,
            height: camera.height,
            fx,
            fy,
            cx,
            cy,
        }
    }
}

const NEAR: f64 = 0.02;

#[derive(Clone, Copy)]
struct ClipVertex {
    position: Vector3<f64>,
    uv: [f64; 2],
}

fn lerp(a: &ClipVertex, b: &ClipVertex, t: f64) -> ClipVertex {
    ClipVertex {
        position: a.position + (b.position - a.position) * t,
        uv: [
            a.uv[0] + (b.uv[0] - a.uv[0]) * t,
            a.uv[1] + (b.uv[1] - a.uv[1]) * t,
        ],
    }
}

/// Sutherland–Hodgman against z ≥ NEAR.
fn clip_near(polygon: &[ClipVertex]) -> Vec<ClipVertex> {
    let mut out = Vec::with_capacity(polygon.len() + 2);
    for i in 0..polygon.len() {
        let (a, b) = (&polygon[i], &polygon[(i + 1) % polygon.len()]);
        let (a_in, b_in) = (a.position.z >= NEAR, b.position.z >= NEAR);
        if a_in {
            out.push(*a);
        }
        if a_in != b_in {
            let t = (NEAR - a.position.z) / (b.position.z - a.position.z);
            out.push(lerp(a, b, t));
        }
    }
    out
}

fn sample_bilinear(texture: &RgbImage, u: f64, v: f64) -> [f64; 3] {
    let (w, h) = (texture.width() as i64, texture.height() as i64);
    let x = wrap(u) * w as f64 - 0.5;
    let y = wrap(v) * h as f64 - 0.5;
    let (x0, y0) = (floor(x), floor(y));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let data = texture.data();
    let at = |xi: i64, yi: i64| {
        let (xi, yi) = (xi.rem_euclid(w), yi.rem_euclid(h));
        data[(yi * w + xi) as usize]
    };
    let (p00, p10, p01, p11) = (
        at(x0, y0),
        at(x0 + 1, y0),
        at(x0, y0 + 1),
        at(x0 + 1, y0 + 1),
    );
    let mut out = [0.0; 3];
    for c in 0..3 {
        let top = f64::from(p00[c]) * (1.0 - fx) + f64::from(p10[c]) * fx;
        let bottom = f64::from(p01[c]) * (1.0 - fx) + f64::from(p11[c]) * fx;
        out[c] = top * (1.0 - fy) + bottom * fy;
    }
    out
}

/// `u.rem_euclid(1.0)`, bit for bit, without its libm `fmod`: the integer part comes off
/// exactly, and below zero both add one to the same exact remainder; a zero keeps `u`'s
/// sign, as `fmod`'s does.
fn wrap(u: f64) -> f64 {
    if u.abs() < 4.5e15 {
        let r = u - floor(u) as f64;
        if r == 0.0 {
            0.0f64.copysign(u)
        } else {
            r
        }
    } else {
        u.rem_euclid(1.0)
    }
}

/// One clipped, projected triangle: per corner the screen position, 1/z, u/z and v/z.
type Projected = [[f64; 5]; 3];

/// Prepared triangles in chunks of consecutive source triangles, in order. Kept chunked:
/// joining them copied about 10 MB per frame of a 100k-triangle mesh on one thread.
type Prepared = Vec<Vec<(Projected, u32)>>;

/// Clips each triangle against the near plane and projects it; the fan pieces of a clipped
/// triangle keep the index of the triangle they came from. Triangles wholly outside the
/// image are dropped.
fn project_triangles(
    in_camera: &[Vector3<f64>],
    count: usize,
    triangle: impl Fn(usize) -> ([u32; 3], [[f64; 2]; 3]) + Sync,
    camera: &Pinhole,
) -> Prepared {
    let project = |c: &ClipVertex| {
        let iz = 1.0 / c.position.z;
        [
            camera.fx * c.position.x * iz + camera.cx,
            camera.fy * c.position.y * iz + camera.cy,
            iz,
            c.uv[0] * iz,
            c.uv[1] * iz,
        ]
    };
    let (w, h) = (camera.width as f64, camera.height as f64);
    let on_screen = |t: &Projected| {
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for p in t {
            (x0, x1, y0, y1) = (x0.min(p[0]), x1.max(p[0]), y0.min(p[1]), y1.max(p[1]));
        }
        x1 >= 0.0 && y1 >= 0.0 && x0 <= w - 1.0 && y0 <= h - 1.0
    };
    let project_one = |index: usize, prepared: &mut Vec<(Projected, u32)>| {
        let (vertices, uvs) = triangle(index);
        let corners = [0, 1, 2].map(|i| ClipVertex {
            position: in_camera[vertices[i] as usize],
            uv: uvs[i],
        });
        let in_front = corners.iter().filter(|c| c.position.z >= NEAR).count();
        if in_front == 0 {
            return;
        }
        if in_front == 3 {
            let t = corners.map(|c| project(&c));
            if on_screen(&t) {
                prepared.push((t, index as u32));
            }
            return;
        }
        let polygon = clip_near(&corners);
        if polygon.len() < 3 {
            return;
        }
        let projected: Vec<[f64; 5]> = polygon.iter().map(project).collect();
        for k in 1..projected.len() - 1 {
            let t = [projected[0], projected[k], projected[k + 1]];
            if on_screen(&t) {
                prepared.push((t, index as u32));
            }
        }
    };
    // Chunks in order, so the result is the serial one whatever the thread count.
    (0..count.div_ceil(PROJECT_CHUNK))
        .into_par_iter()
        .map(|chunk| {
            let first = chunk * PROJECT_CHUNK;
            let mut prepared = Vec::with_capacity(PROJECT_CHUNK);
            for index in first..(first + PROJECT_CHUNK).min(count) {
                project_one(index, &mut prepared);
            }
            prepared
        })
        .collect()
}

/// Triangles per parallel task of [`project_triangles`].
const PROJECT_CHUNK: usize = 4096;

/// For each band of rows, the prepared triangles that reach into it, in order, as (chunk,
/// position in it). Chunks are binned in parallel and their bins joined in chunk order.
fn bin_by_band(prepared: &Prepared, height: usize) -> Vec<Vec<(u32, u32)>> {
    let bands = height.div_ceil(BAND).max(1);
    let per_chunk: Vec<Vec<Vec<u32>>> = prepared
        .par_iter()
        .map(|chunk| {
            let mut bins = vec![Vec::new(); bands];
            for (i, (t, _)) in chunk.iter().enumerate() {
                let y0 = ceil(t.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min)).max(0);
                let y1 = floor(t.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max));
                if y1 < y0 {
                    continue;
                }
                let (first, last) = (y0 as usize / BAND, (y1 as usize / BAND).min(bands - 1));
                for bin in bins.iter_mut().take(last + 1).skip(first) {
                    bin.push(i as u32);
                }
            }
            bins
        })
        .collect();
    (0..bands)
        .into_par_iter()
        .map(|band| {
            per_chunk
                .iter()
                .enumerate()
                .flat_map(|(c, bins)| bins[band].iter().map(move |&i| (c as u32, i)))
                .collect()
        })
        .collect()
}

/// Rows per band of the parallel rasterisation; each band owns its rows, so the result does
/// not depend on the thread count.
const BAND: usize = 16;

/// Renders colour and depth (along the optical axis, metres; 0 where empty) of the scene
/// seen from `camera_from_world`; pixels nothing covers get `background`.
pub fn render(
    scene: &TexturedScene,
    camera: &Pinhole,
    camera_from_world: &Isometry3<f64>,
    background: [u8; 3],
) -> (RgbImage, DepthImage) {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut colour = vec![[0.0f64; 3]; w * h];
    let mut inverse_depth = vec![0.0f64; w * h];
    let in_camera: Vec<Vector3<f64>> = scene
        .vertices
        .par_iter()
        .map(|v| (camera_from_world * Point3::from(*v)).coords)
        .collect();
    let prepared = project_triangles(
        &in_camera,
        scene.triangles.len(),
        |i| (scene.triangles[i].vertices, scene.triangles[i].uvs),
        camera,
    );
    let bins = bin_by_band(&prepared, h);
    colour
        .par_chunks_mut(BAND * w)
        .zip(inverse_depth.par_chunks_mut(BAND * w))
        .enumerate()
        .for_each(|(band, (colour, inverse_depth))| {
            let rows = (band * BAND, (band * BAND + colour.len() / w).min(h));
            for (v, index) in bins[band]
                .iter()
                .map(|&(c, i)| &prepared[c as usize][i as usize])
            {
                let triangle = &scene.triangles[*index as usize];
                let texture = &scene.textures[triangle.texture as usize];
                scan_triangle(v, (w, rows), inverse_depth, |pixel, iz, b| {
                    let u = (b[0] * v[0][3] + b[1] * v[1][3] + b[2] * v[2][3]) / iz;
                    let t = (b[0] * v[0][4] + b[1] * v[1][4] + b[2] * v[2][4]) / iz;
                    let sample = sample_bilinear(texture, u, t);
                    colour[pixel] = sample.map(|c| c * triangle.shade);
                });
            }
        });
    let mut image = RgbImage::filled(camera.width, camera.height, background);
    let mut depth = DepthImage::filled(camera.width, camera.height, 0.0);
    for (i, (c, iz)) in colour.iter().zip(&inverse_depth).enumerate() {
        if *iz > 0.0 {
            image.data_mut()[i] = c.map(|v| v.round().clamp(0.0, 255.0) as u8);
            depth.data_mut()[i] = (1.0 / iz) as f32;
        }
    }
    (image, depth)
}

/// Marks pixels no triangle covers in [`render_depth_and_ids`].
pub const NO_TRIANGLE: u32 = u32::MAX;

/// Depth along the optical axis (0 where empty) and, per pixel, the index of the nearest
/// triangle ([`NO_TRIANGLE`] where empty): what a view sees of a plain mesh.
pub fn render_depth_and_ids(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    camera: &Pinhole,
    camera_from_world: &Isometry3<f64>,
) -> (DepthImage, Vec<u32>) {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut ids = vec![NO_TRIANGLE; w * h];
    let mut inverse_depth = vec![0.0f64; w * h];
    let in_camera: Vec<Vector3<f64>> = positions
        .par_iter()
        .map(|v| (camera_from_world * Point3::from(v.map(f64::from))).coords)
        .collect();
    let prepared = project_triangles(
        &in_camera,
        triangles.len(),
        |i| (triangles[i], [[0.0; 2]; 3]),
        camera,
    );
    let bins = bin_by_band(&prepared, h);
    ids.par_chunks_mut(BAND * w)
        .zip(inverse_depth.par_chunks_mut(BAND * w))
        .enumerate()
        .for_each(|(band, (ids, inverse_depth))| {
            let rows = (band * BAND, (band * BAND + ids.len() / w).min(h));
            for (v, index) in bins[band]
                .iter()
                .map(|&(c, i)| &prepared[c as usize][i as usize])
            {
                scan_triangle(v, (w, rows), inverse_depth, |pixel, _, _| {
                    ids[pixel] = *index
                });
            }
        });
    let depth = inverse_depth
        .par_iter()
        .map(|iz| if *iz > 0.0 { (1.0 / iz) as f32 } else { 0.0 })
        .collect();
    let depth = DepthImage::from_vec(camera.width, camera.height, depth)
        .unwrap_or_else(|_| DepthImage::filled(camera.width, camera.height, 0.0));
    (depth, ids)
}

/// Depth images of a mesh as a real camera sees it, its lens distortion included: the
/// mesh is drawn by an ideal pinhole wide enough to hold the whole undistorted image, and
/// each pixel of the camera looks its depth up there (a table made once per camera).
pub struct LensDepth {
    camera: crate::camera::Camera,
    pinhole: Pinhole,
    /// Per camera pixel, its index in the pinhole image ([`NO_TRIANGLE`] where the lens
    /// model cannot be inverted); empty for a camera without distortion.
    lookup: Vec<u32>,
}

impl LensDepth {
    pub fn new(camera: &crate::camera::Camera) -> LensDepth {
        let pinhole = Pinhole::of(camera);
        if !camera.has_distortion() {
            return LensDepth {
                camera: *camera,
                pinhole,
                lookup: Vec::new(),
            };
        }
        let (w, h) = (camera.width as usize, camera.height as usize);
        let undistorted: Vec<Option<nalgebra::Point2<f64>>> = (0..w * h)
            .into_par_iter()
            .map(|i| camera.undistort_pixel(&nalgebra::Point2::new((i % w) as f64, (i / w) as f64)))
            .collect();
        let (mut low, mut high) = ([0.0f64; 2], [(w - 1) as f64, (h - 1) as f64]);
        for p in undistorted.iter().flatten() {
            low = [low[0].min(p.x), low[1].min(p.y)];
            high = [high[0].max(p.x), high[1].max(p.y)];
        }
        // A strongly distorting lens can send its corners far out; twice the size is enough
        // for what the camera sees of a model.
        let x0 = low[0].floor().max(-(w as f64) / 2.0);
        let y0 = low[1].floor().max(-(h as f64) / 2.0);
        let x1 = high[0].ceil().min(1.5 * w as f64);
        let y1 = high[1].ceil().min(1.5 * h as f64);
        let padded = Pinhole {
            width: (x1 - x0) as u32 + 1,
            height: (y1 - y0) as u32 + 1,
            cx: pinhole.cx - x0,
            cy: pinhole.cy - y0,
            ..pinhole
        };
        let lookup = undistorted
            .iter()
            .map(|p| match p {
                Some(p) => {
                    let (x, y) = ((p.x - x0).round(), (p.y - y0).round());
                    if x >= 0.0
                        && y >= 0.0
                        && x < f64::from(padded.width)
                        && y < f64::from(padded.height)
                    {
                        y as u32 * padded.width + x as u32
                    } else {
                        NO_TRIANGLE
                    }
                }
                None => NO_TRIANGLE,
            })
            .collect();
        LensDepth {
            camera: *camera,
            pinhole: padded,
            lookup,
        }
    }

    /// The camera this table was made for.
    pub fn camera(&self) -> &crate::camera::Camera {
        &self.camera
    }

    /// Depth along the optical axis at each camera pixel (0 where the mesh is not seen).
    pub fn render(
        &self,
        positions: &[[f32; 3]],
        triangles: &[[u32; 3]],
        camera_from_world: &Isometry3<f64>,
    ) -> DepthImage {
        let (depth, _) =
            render_depth_and_ids(positions, triangles, &self.pinhole, camera_from_world);
        if self.lookup.is_empty() {
            return depth;
        }
        let values = self
            .lookup
            .iter()
            .map(|&i| {
                if i == NO_TRIANGLE {
                    0.0
                } else {
                    depth.data()[i as usize]
                }
            })
            .collect();
        DepthImage::from_vec(self.camera.width, self.camera.height, values)
            .unwrap_or_else(|_| DepthImage::filled(self.camera.width, self.camera.height, 0.0))
    }
}

/// `x.floor()` as an integer, exactly, without the libm call that targets without SSE4.1
/// make of it (twice per triangle and band). Beyond `i64`'s range it saturates, which the
/// callers' clamps to the image absorb as they did the infinite float.
fn floor(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// `x.ceil()` as an integer, as [`floor`].
fn ceil(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) < x {
        t.saturating_add(1)
    } else {
        t
    }
}

/// Visits the pixels of rows `first..end` where the triangle is nearer than `inverse_depth`
/// holds, updating it; `visit` gets the pixel's index in the band, 1/z and the screen-space
/// barycentric weights.
fn scan_triangle(
    v: &Projected,
    (w, (first, end)): (usize, (usize, usize)),
    inverse_depth: &mut [f64],
    mut visit: impl FnMut(usize, f64, [f64; 3]),
) {
    let edge = |a: &[f64; 5], b: &[f64; 5], x: f64, y: f64| {
        (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0])
    };
    let area = edge(&v[0], &v[1], v[2][0], v[2][1]);
    if area.abs() < 1e-12 {
        return;
    }
    let low = |c: usize| ceil(v.iter().map(|p| p[c]).fold(f64::INFINITY, f64::min));
    let high = |c: usize| floor(v.iter().map(|p| p[c]).fold(f64::NEG_INFINITY, f64::max));
    let min_x = low(0).max(0) as usize;
    let max_x = high(0).min(w as i64 - 1);
    let min_y = low(1).max(first as i64) as usize;
    let max_y = high(1).min(end as i64 - 1);
    if max_x < 0 || max_y < first as i64 {
        return;
    }
    let (max_x, max_y) = (max_x as usize, max_y as usize);
    for y in min_y..=max_y {
        for x in min_x..=max_x {
            let (px, py) = (x as f64, y as f64);
            let w0 = edge(&v[1], &v[2], px, py) / area;
            let w1 = edge(&v[2], &v[0], px, py) / area;
            let w2 = 1.0 - w0 - w1;
            // Shared edges: a pixel exactly on one belongs to the triangle with the larger index
            // of the tie, which the depth test resolves; small negative slack closes cracks.
            if w0 < -1e-9 || w1 < -1e-9 || w2 < -1e-9 {
                continue;
            }
            let iz = w0 * v[0][2] + w1 * v[1][2] + w2 * v[2][2];
            let index = (y - first) * w + x;
            if iz <= inverse_depth[index] {
                continue;
            }
            inverse_depth[index] = iz;
            visit(index, iz, [w0, w1, w2]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integer_floor_ceil_and_wrap_agree_with_libm_bit_for_bit() {
        let mut values = vec![0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 2.5, -2.5, 1e-300, -1e-20];
        values.extend([1e15, -1e15, 4.4e15, 1e300, -1e300]);
        values.extend([
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::EPSILON,
            1.0 - f64::EPSILON,
        ]);
        // Deterministic pseudo-random values over many magnitudes.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..20_000 {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            let unit = (state >> 11) as f64 / (1u64 << 53) as f64;
            let exponent = ((state >> 3) % 40) as i32 - 20;
            values.push((unit - 0.5) * 2f64.powi(exponent));
        }
        for &x in &values {
            if x.abs() < 9e18 {
                assert_eq!(floor(x) as f64, x.floor(), "floor {x:e}");
                assert_eq!(ceil(x) as f64, x.ceil(), "ceil {x:e}");
            }
            assert_eq!(wrap(x).to_bits(), x.rem_euclid(1.0).to_bits(), "wrap {x:e}");
        }
        assert_eq!(
            (floor(f64::INFINITY), ceil(f64::INFINITY)),
            (i64::MAX, i64::MAX)
        );
        assert_eq!((floor(-1e300), ceil(-1e300)), (i64::MIN, i64::MIN));
    }

    fn plane_scene(z: f64) -> TexturedScene {
        let texture = RgbImage::filled(4, 4, [100, 150, 200]);
        TexturedScene {
            vertices: vec![
                [-1.0, -1.0, z],
                [1.0, -1.0, z],
                [1.0, 1.0, z],
                [-1.0, 1.0, z],
            ],
            triangles: vec![
                SceneTriangle {
                    vertices: [0, 1, 2],
                    uvs: [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]],
                    texture: 0,
                    shade: 1.0,
                },
                SceneTriangle {
                    vertices: [0, 2, 3],
                    uvs: [[0.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
                    texture: 0,
                    shade: 1.0,
                },
            ],
            textures: vec![texture],
        }
    }

    const CAMERA: Pinhole = Pinhole {
        width: 40,
        height: 30,
        fx: 20.0,
        fy: 20.0,
        cx: 19.5,
        cy: 14.5,
    };

    #[test]
    fn lens_depth_follows_the_distorted_rays() {
        // A plane tilted about y: depth changes across the image, so a pixel looked up in
        // the wrong place shows.
        let positions: Vec<[f32; 3]> = vec![
            [-7.0, -7.0, 0.4],
            [7.0, -7.0, 4.6],
            [7.0, 7.0, 4.6],
            [-7.0, 7.0, 0.4],
        ];
        let triangles = vec![[0u32, 1, 2], [0, 2, 3]];
        let mut pinhole = crate::camera::Pinhole::ideal(30.0, 30.0, 19.5, 14.5);
        pinhole.k1 = -0.35;
        pinhole.k2 = 0.1;
        let camera = crate::camera::Camera::pinhole(40, 30, pinhole);
        let lens = LensDepth::new(&camera);
        let depth = lens.render(&positions, &triangles, &Isometry3::identity());
        for (x, y) in [(0u32, 0u32), (39, 29), (5, 25), (20, 15)] {
            let ray = camera
                .unproject(&nalgebra::Point2::new(f64::from(x), f64::from(y)))
                .unwrap();
            // Plane z = 2.5 + 0.3 x: along the ray (x = r.x z), z = 2.5 / (1 − 0.3 r.x).
            let expected = 2.5 / (1.0 - 0.3 * ray.x);
            let found = f64::from(*depth.get(x, y).unwrap());
            // Nearest-pixel lookup in the pinhole image: within a pixel's change of depth.
            assert!(
                (found - expected).abs() < 0.02 * expected,
                "({x}, {y}): {found} against {expected}"
            );
        }
    }

    #[test]
    fn depth_and_ids_name_the_nearer_triangle() {
        let scene = plane_scene(0.5);
        let positions: Vec<[f32; 3]> = scene.vertices.iter().map(|v| v.map(|c| c as f32)).collect();
        let triangles: Vec<[u32; 3]> = scene.triangles.iter().map(|t| t.vertices).collect();
        let (depth, ids) =
            render_depth_and_ids(&positions, &triangles, &CAMERA, &Isometry3::identity());
        assert!(depth.data().iter().all(|d| (*d - 0.5).abs() < 1e-6));
        // The diagonal from (-1,-1) to (1,1) splits the view: triangle 0 below-right of it.
        assert_eq!(ids[5 * 40 + 35], 0);
        assert_eq!(ids[25 * 40 + 5], 1);
        let (empty, none) = render_depth_and_ids(
            &positions,
            &triangles,
            &CAMERA,
            &Isometry3::translation(0.0, 0.0, -2.0),
        );
        assert!(empty.data().iter().all(|d| *d == 0.0));
        assert!(none.iter().all(|i| *i == NO_TRIANGLE));
    }

    #[test]
    fn plane_in_front_fills_the_view_with_exact_depth() {
        let (image, depth) = render(
            &plane_scene(0.5),
            &CAMERA,
            &Isometry3::identity(),
            [0, 0, 0],
        );
        assert!(image.data().iter().all(|p| *p == [100, 150, 200]));
        assert!(depth.data().iter().all(|d| (*d - 0.5).abs() < 1e-6));
    }

    #[test]
    fn nearer_surface_wins_and_behind_camera_is_empty() {
        let mut scene = plane_scene(2.0);
        let near = plane_scene(1.0);
        let offset = scene.vertices.len() as u32;
        scene.vertices.extend(near.vertices);
        scene.textures.push(RgbImage::filled(2, 2, [9, 9, 9]));
        for mut t in near.triangles {
            t.vertices = t.vertices.map(|i| i + offset);
            t.texture = 1;
            scene.triangles.push(t);
        }
        let (image, depth) = render(&scene, &CAMERA, &Isometry3::identity(), [0, 0, 0]);
        assert_eq!(image.get(20, 15), Some(&[9, 9, 9]));
        assert!((depth.get(20, 15).unwrap() - 1.0).abs() < 1e-6);

        let behind = render(
            &plane_scene(-1.0),
            &CAMERA,
            &Isometry3::identity(),
            [1, 2, 3],
        );
        assert!(behind.0.data().iter().all(|p| *p == [1, 2, 3]));
        assert!(behind.1.data().iter().all(|d| *d == 0.0));
    }

    #[test]
    fn plane_crossing_the_near_plane_is_clipped_not_dropped() {
        // A floor under the camera runs from behind it to far ahead.
        let texture = RgbImage::filled(2, 2, [50, 50, 50]);
        let scene = TexturedScene {
            vertices: vec![
                [-5.0, 0.5, -2.0],
                [5.0, 0.5, -2.0],
                [5.0, 0.5, 10.0],
                [-5.0, 0.5, 10.0],
            ],
            triangles: vec![
                SceneTriangle {
                    vertices: [0, 1, 2],
                    uvs: [[0.0; 2]; 3],
                    texture: 0,
                    shade: 1.0,
                },
                SceneTriangle {
                    vertices: [0, 2, 3],
                    uvs: [[0.0; 2]; 3],
                    texture: 0,
                    shade: 1.0,
                },
            ],
            textures: vec![texture],
        };
        let (_, depth) = render(&scene, &CAMERA, &Isometry3::identity(), [0, 0, 0]);
        // Bottom row sees the floor at z = fy·0.5/(29 − cy) = 10/14.5.
        let z = depth.get(20, 29).unwrap();
        assert!((f64::from(*z) - 10.0 / 14.5).abs() < 1e-4, "{z}");
        assert_eq!(*depth.get(20, 5).unwrap(), 0.0);
    }

    #[test]
    fn texture_coordinates_are_perspective_correct() {
        // A plane tilted in depth: the texture's middle must land where the plane's middle projects.
        let mut texture = RgbImage::filled(2, 1, [0, 0, 0]);
        texture.set(1, 0, [255, 255, 255]);
        let scene = TexturedScene {
            vertices: vec![
                [-1.0, -1.0, 1.0],
                [1.0, -1.0, 3.0],
                [1.0, 1.0, 3.0],
                [-1.0, 1.0, 1.0],
            ],
            triangles: vec![
                SceneTriangle {
                    vertices: [0, 1, 2],
                    uvs: [[0.25, 0.5], [0.75, 0.5], [0.75, 0.5]],
                    texture: 0,
                    shade: 1.0,
                },
                SceneTriangle {
                    vertices: [0, 2, 3],
                    uvs: [[0.25, 0.5], [0.75, 0.5], [0.25, 0.5]],
                    texture: 0,
                    shade: 1.0,
                },
            ],
            textures: vec![texture],
        };
        let camera = Pinhole {
            width: 201,
            height: 3,
            fx: 100.0,
            fy: 100.0,
            cx: 100.0,
            cy: 1.0,
        };
        let (image, _) = render(&scene, &camera, &Isometry3::identity(), [0, 0, 0]);
        // The plane's midpoint (0, 0, 2) projects to x = 100; u there is 0.5 → grey 127.5.
        let middle = image.get(100, 1).unwrap()[0];
        assert!((i32::from(middle) - 128).abs() <= 2, "{middle}");
    }
}
