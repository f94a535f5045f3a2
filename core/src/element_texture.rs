//! An element's texture (DESIGN §7): the model seen along the element's normal, cut to the
//! element's shape and tinted so it stands out against the real part; and its decoding.
//!
//! The texture covers the element's box: texel (a, b) of a W × H texture shows the element
//! point `x = ((a + ½)/W − ½)·width`, `y = (½ − (b + ½)/H)·height` (rows run down, y up).
use base64::Engine as _;
use nalgebra::{Isometry3, Point2, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::{
    camera::{Camera, Pinhole},
    instructions::{ControlElement, ElementTexture},
    motion,
    roles::RenderedView,
    shapes::Region,
    Se3,
};

/// How textures are made: size and tint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TextureOptions {
    /// Texels along the element's longer side.
    pub size_px: u32,
    /// Factor on the red channel (above 1 amplifies).
    pub red_gain: f64,
    /// Factor on green and blue (below 1 reduces).
    pub other_gain: f64,
}

impl Default for TextureOptions {
    fn default() -> Self {
        TextureOptions {
            size_px: 64,
            red_gain: 1.5,
            other_gain: 0.6,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TextureError {
    #[error("element {element:?}: texture: {message}")]
    Decode { element: String, message: String },
    #[error("element {element:?}: the rendered view is {found}, the texture camera is {expected}")]
    ViewSize {
        element: String,
        found: String,
        expected: String,
    },
    #[error("element {element:?}: encoding its texture: {message}")]
    Encode { element: String, message: String },
}

/// Texture size for an element: `size_px` along the longer side, the aspect kept.
pub fn texture_size(element: &ControlElement, size_px: u32) -> (u32, u32) {
    let size = f64::from(size_px.max(2));
    let (w, h) = (element.width, element.height);
    if w >= h {
        (size as u32, ((size * h / w).round() as u32).max(2))
    } else {
        (((size * w / h).round() as u32).max(2), size as u32)
    }
}

/// The virtual camera the texture is rendered from: on the normal, looking back at the
/// anchor, its image rows along the element's −y, framing the element's box with a margin.
pub fn texture_camera(element: &ControlElement, size_px: u32) -> (Camera, Se3, f64) {
    let (tw, th) = texture_size(element, size_px);
    // Twice the texture size, so the cut samples a view finer than itself.
    let (width, height) = (2 * tw, 2 * th);
    let distance = (2.0 * element.width.max(element.height)).max(0.1);
    // 10 % margin around the box.
    let focal = f64::from(width) * distance / (1.1 * element.width);
    let pinhole = Pinhole::ideal(
        focal,
        focal,
        f64::from(width - 1) / 2.0,
        f64::from(height - 1) / 2.0,
    );
    let camera = Camera::pinhole(width, height, pinhole);
    let rest = motion::world_from_anchor(&element.anchor);
    let (x, y, z) = (
        rest.rotation * Vector3::x(),
        rest.rotation * Vector3::y(),
        rest.rotation * Vector3::z(),
    );
    // Camera axes: x along the element's x, y down (−y), z forward (−normal).
    let rotation = Rotation3::from_basis_unchecked(&[x, -y, -z]);
    let centre = rest.translation.vector + z * distance;
    let world_from_camera = Isometry3::from_parts(
        Translation3::from(centre),
        UnitQuaternion::from_rotation_matrix(&rotation),
    );
    (camera, Se3::from_isometry(&world_from_camera), distance)
}

/// Cuts the element's texture out of `view`, rendered with [`texture_camera`].
pub fn cut(
    element: &ControlElement,
    view: &RenderedView,
    options: &TextureOptions,
) -> Result<ElementTexture, TextureError> {
    let (camera, _, distance) = texture_camera(element, options.size_px);
    if view.image.width() != camera.width || view.image.height() != camera.height {
        return Err(TextureError::ViewSize {
            element: element.id.clone(),
            found: format!("{}×{}", view.image.width(), view.image.height()),
            expected: format!("{}×{}", camera.width, camera.height),
        });
    }
    let (tw, th) = texture_size(element, options.size_px);
    let (fx, fy, cx, cy) = camera.intrinsics();
    let region = Region::new(&element.shape, element.width, element.height);
    let mut rgba = Vec::with_capacity((tw * th * 4) as usize);
    for b in 0..th {
        for a in 0..tw {
            let x = ((f64::from(a) + 0.5) / f64::from(tw) - 0.5) * element.width;
            let y = (0.5 - (f64::from(b) + 0.5) / f64::from(th)) * element.height;
            let pixel = Point2::new(fx * x / distance + cx, -fy * y / distance + cy);
            let covered = view
                .coverage
                .get(pixel.x.round() as u32, pixel.y.round() as u32)
                .is_some_and(|c| *c > 0);
            let colour = sample_rgb(&view.image, pixel.x, pixel.y);
            let inside = region.signed_distance(x, y) <= 0.0;
            let tint = |value: f64, gain: f64| (value * gain).round().clamp(0.0, 255.0) as u8;
            rgba.extend_from_slice(&[
                tint(colour[0], options.red_gain),
                tint(colour[1], options.other_gain),
                tint(colour[2], options.other_gain),
                if inside && covered { 255 } else { 0 },
            ]);
        }
    }
    let encode_error = |message: String| TextureError::Encode {
        element: element.id.clone(),
        message,
    };
    let buffer = ::image::RgbaImage::from_raw(tw, th, rgba)
        .ok_or_else(|| encode_error("wrong pixel count".into()))?;
    let mut png = std::io::Cursor::new(Vec::new());
    buffer
        .write_to(&mut png, ::image::ImageFormat::Png)
        .map_err(|e| encode_error(e.to_string()))?;
    Ok(ElementTexture {
        width: tw,
        height: th,
        png_base64: base64::engine::general_purpose::STANDARD.encode(png.into_inner()),
        red_gain: options.red_gain,
        other_gain: options.other_gain,
    })
}

/// Bilinear interpolation of `N` channels at texel coordinates (x, y) of a `width` ×
/// `height` grid whose texel (i, j) is `texel(i, j)`; edges clamped.
fn bilinear<const N: usize>(
    (width, height): (u32, u32),
    x: f64,
    y: f64,
    texel: impl Fn(i64, i64) -> [u8; N],
) -> [f64; N] {
    let (w, h) = (i64::from(width), i64::from(height));
    let x = x.clamp(0.0, (w - 1) as f64);
    let y = y.clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x.floor() as i64, y.floor() as i64);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let corners = [texel(x0, y0), texel(x1, y0), texel(x0, y1), texel(x1, y1)];
    std::array::from_fn(|c| {
        let [a, b, d, e] = corners.map(|t| f64::from(t[c]));
        let top = a * (1.0 - fx) + b * fx;
        let bottom = d * (1.0 - fx) + e * fx;
        top * (1.0 - fy) + bottom * fy
    })
}

fn sample_rgb(image: &crate::RgbImage, x: f64, y: f64) -> [f64; 3] {
    bilinear((image.width(), image.height()), x, y, |x, y| {
        image.get(x as u32, y as u32).copied().unwrap_or([0; 3])
    })
}

/// The PNG bytes of a stored texture.
pub fn png_bytes(
    element: &ControlElement,
    texture: &ElementTexture,
) -> Result<Vec<u8>, TextureError> {
    base64::engine::general_purpose::STANDARD
        .decode(texture.png_base64.as_bytes())
        .map_err(|e| TextureError::Decode {
            element: element.id.clone(),
            message: format!("png_base64 is not base64: {e}"),
        })
}

/// A decoded texture: RGBA texels, row-major.
#[derive(Clone, Debug)]
pub struct Texels {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<[u8; 4]>,
}

impl Texels {
    /// Bilinear RGBA at texture coordinates `u, v` in 0..1 (edges clamped).
    pub fn sample(&self, u: f64, v: f64) -> [f64; 4] {
        let (w, h) = (f64::from(self.width), f64::from(self.height));
        bilinear(
            (self.width, self.height),
            u * w - 0.5,
            v * h - 0.5,
            |x, y| self.rgba[(y * i64::from(self.width) + x) as usize],
        )
    }
}

/// Decodes an element's texture, checking it is the size the file says.
pub fn decode(element: &ControlElement, texture: &ElementTexture) -> Result<Texels, TextureError> {
    let bytes = png_bytes(element, texture)?;
    let image = ::image::load_from_memory_with_format(&bytes, ::image::ImageFormat::Png)
        .map_err(|e| TextureError::Decode {
            element: element.id.clone(),
            message: format!("png_base64 is not a PNG: {e}"),
        })?
        .to_rgba8();
    if image.width() != texture.width || image.height() != texture.height || image.width() == 0 {
        return Err(TextureError::Decode {
            element: element.id.clone(),
            message: format!(
                "the PNG is {}×{}, the file says {}×{}",
                image.width(),
                image.height(),
                texture.width,
                texture.height
            ),
        });
    }
    Ok(Texels {
        width: image.width(),
        height: image.height(),
        rgba: image.pixels().map(|p| p.0).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{
        instructions::{Anchor, Motion, Pivot, Shape},
        DepthImage, GrayImage, RgbImage,
    };

    fn element() -> ControlElement {
        ControlElement {
            id: "knob".into(),
            label: None,
            shape: Shape::Circle,
            anchor: Anchor {
                position: [0.0, 0.0, 1.0],
                normal: [0.0, 0.0, -1.0],
                axis: [1.0, 0.0, 0.0],
            },
            width: 0.1,
            height: 0.05,
            pivot: Pivot::Centre,
            texture: None,
            motion: Motion::None,
        }
    }

    #[test]
    fn texture_camera_looks_at_the_anchor_along_the_normal() {
        let e = element();
        let (camera, world_from_camera, distance) = texture_camera(&e, 64);
        let camera_from_world = world_from_camera.to_isometry().inverse();
        let anchor = camera_from_world * nalgebra::Point3::from(e.anchor.position);
        assert!((anchor.coords - Vector3::new(0.0, 0.0, distance)).norm() < 1e-12);
        // The element's +x end is on the right, its +y (up) end above the centre.
        let right = camera
            .project(&(camera_from_world * nalgebra::Point3::new(0.05, 0.0, 1.0)).coords)
            .unwrap();
        assert!(right.x > camera.intrinsics().2 && right.x < f64::from(camera.width));
        assert_eq!(texture_size(&e, 64), (64, 32));
    }

    #[test]
    fn cut_tints_masks_and_round_trips() {
        let e = element();
        let options = TextureOptions::default();
        let (camera, _, _) = texture_camera(&e, 32);
        let (w, h) = (camera.width, camera.height);
        let view = RenderedView {
            image: RgbImage::filled(w, h, [100, 100, 100]),
            coverage: GrayImage::filled(w, h, 255),
            depth: DepthImage::filled(w, h, 1.0),
        };
        let options = TextureOptions {
            size_px: 32,
            ..options
        };
        let texture = cut(&e, &view, &options).unwrap();
        let texels = decode(&e, &texture).unwrap();
        assert_eq!((texels.width, texels.height), (32, 16));
        let centre = texels.rgba[(8 * 32 + 16) as usize];
        assert_eq!(centre, [150, 60, 60, 255]);
        // A corner of the box lies outside the circle.
        assert_eq!(texels.rgba[0][3], 0);
        let mut broken = texture.clone();
        broken.png_base64 = "not base64!".into();
        let error = decode(&e, &broken).unwrap_err().to_string();
        assert!(
            error.contains("knob") && error.contains("base64"),
            "{error}"
        );
    }
}
