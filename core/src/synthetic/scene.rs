//! The synthetic scene: a control panel on a table — a box with knobs, push buttons, a
//! small door and a lever, a row of keys in front — against textured walls and floor. World
//! frame: z up, metres, the table top at z = 0, the panel's front facing −y.
use nalgebra::Vector3;

use super::{
    raster::{SceneTriangle, TexturedScene},
    texture::{make_texture, Material},
};
use crate::{
    instructions::{
        Anchor, ControlElement, ElementTransform, Instructions, Motion, Pivot, Pulse, Repeat,
        Shape, Step,
    },
    mesh::Mesh,
};

/// Where the trajectory looks: the middle of the panel's front.
pub const PANEL_CENTRE: [f64; 3] = [0.0, 0.05, 0.15];

const LIGHT: [f64; 3] = [0.3, -0.5, 0.8];

pub struct Scene {
    pub geometry: TexturedScene,
    /// The same surfaces as a plain mesh, for evaluation (metres).
    pub mesh: Mesh,
    /// Reference control elements on the knobs, keys, door, button and lever.
    pub instructions: Instructions,
    /// The table and what stands on it (min, max corners): the part the sequence films, as
    /// opposed to the room.
    pub focus: [[f64; 3]; 2],
}

struct Builder {
    scene: TexturedScene,
    mesh: Mesh,
    texture_colours: Vec<[u8; 3]>,
}

impl Builder {
    fn texture(&mut self, material: Material, seed: u64) -> u16 {
        let texture = make_texture(256, material, seed);
        let n = texture.data().len() as f64;
        let mean = texture.data().iter().fold([0.0; 3], |acc, p| {
            [
                acc[0] + f64::from(p[0]),
                acc[1] + f64::from(p[1]),
                acc[2] + f64::from(p[2]),
            ]
        });
        self.texture_colours.push([
            (mean[0] / n) as u8,
            (mean[1] / n) as u8,
            (mean[2] / n) as u8,
        ]);
        self.scene.textures.push(texture);
        (self.scene.textures.len() - 1) as u16
    }

    /// A planar quad `origin + a·s + b·t`, s, t ∈ [0, 1]; texture repeats every `repeat_m`.
    fn quad(
        &mut self,
        origin: Vector3<f64>,
        a: Vector3<f64>,
        b: Vector3<f64>,
        texture: u16,
        repeat_m: f64,
    ) {
        let corners = [origin, origin + a, origin + a + b, origin + b];
        let base = self.scene.vertices.len() as u32;
        for c in corners {
            self.scene.vertices.push(c.into());
            self.mesh
                .positions
                .push([c.x as f32, c.y as f32, c.z as f32]);
            self.mesh
                .colours
                .push(self.texture_colours[texture as usize]);
        }
        let (la, lb) = (a.norm() / repeat_m, b.norm() / repeat_m);
        let uv = [[0.0, 0.0], [la, 0.0], [la, lb], [0.0, lb]];
        let normal = a.cross(&b).normalize();
        let shade = 0.62 + 0.38 * normal.dot(&Vector3::from(LIGHT).normalize()).max(0.0);
        for [i, j, k] in [[0usize, 1, 2], [0, 2, 3]] {
            self.scene.triangles.push(SceneTriangle {
                vertices: [base + i as u32, base + j as u32, base + k as u32],
                uvs: [uv[i], uv[j], uv[k]],
                texture,
                shade,
            });
            self.mesh
                .triangles
                .push([base + i as u32, base + j as u32, base + k as u32]);
        }
    }

    /// An axis-aligned box, faces wound outwards.
    fn cuboid(&mut self, min: [f64; 3], max: [f64; 3], texture: u16, repeat_m: f64) {
        let (min, max) = (Vector3::from(min), Vector3::from(max));
        let d = max - min;
        let (x, y, z) = (Vector3::x() * d.x, Vector3::y() * d.y, Vector3::z() * d.z);
        self.quad(min, y, x, texture, repeat_m); // bottom (−z)
        self.quad(min + z, x, y, texture, repeat_m); // top (+z)
        self.quad(min, x, z, texture, repeat_m); // front (−y)
        self.quad(min + y, z, x, texture, repeat_m); // back (+y)
        self.quad(min, z, y, texture, repeat_m); // left (−x)
        self.quad(min + x, y, z, texture, repeat_m); // right (+x)
    }

    /// A cylinder along −y from the plane y = `y_base`, closed at its front.
    fn knob(&mut self, centre_xz: [f64; 2], y_base: f64, radius: f64, length: f64, texture: u16) {
        let segments = 24;
        let point = |k: usize, y: f64| {
            let angle = std::f64::consts::TAU * k as f64 / segments as f64;
            Vector3::new(
                centre_xz[0] + radius * angle.cos(),
                y,
                centre_xz[1] + radius * angle.sin(),
            )
        };
        let front = y_base - length;
        for k in 0..segments {
            let (p0, p1) = (point(k, y_base), point(k + 1, y_base));
            self.quad(p0, p1 - p0, Vector3::new(0.0, -length, 0.0), texture, 0.05);
        }
        // The front cap as a fan, wound to face −y.
        let centre = Vector3::new(centre_xz[0], front, centre_xz[1]);
        for k in 0..segments {
            let (p0, p1) = (point(k, front), point(k + 1, front));
            self.triangle_fan_piece(centre, p0, p1, texture);
        }
    }

    fn triangle_fan_piece(
        &mut self,
        a: Vector3<f64>,
        b: Vector3<f64>,
        c: Vector3<f64>,
        texture: u16,
    ) {
        let base = self.scene.vertices.len() as u32;
        for p in [a, b, c] {
            self.scene.vertices.push(p.into());
            self.mesh
                .positions
                .push([p.x as f32, p.y as f32, p.z as f32]);
            self.mesh
                .colours
                .push(self.texture_colours[texture as usize]);
        }
        let uv = |p: Vector3<f64>| [p.x / 0.05, p.z / 0.05];
        let normal = (b - a).cross(&(c - a)).normalize();
        let shade = 0.62 + 0.38 * normal.dot(&Vector3::from(LIGHT).normalize()).max(0.0);
        self.scene.triangles.push(SceneTriangle {
            vertices: [base, base + 1, base + 2],
            uvs: [uv(a), uv(b), uv(c)],
            texture,
            shade,
        });
        self.mesh.triangles.push([base, base + 1, base + 2]);
    }
}

fn transform(translation: [f64; 3], axis: [f64; 3], degrees: f64) -> ElementTransform {
    ElementTransform {
        translation,
        rotation_axis: axis,
        rotation_deg: degrees,
    }
}

fn element(
    id: &str,
    shape: Shape,
    position: [f64; 3],
    normal: [f64; 3],
    axis: [f64; 3],
    size: (f64, f64),
    pivot: Pivot,
    motion: Motion,
) -> ControlElement {
    ControlElement {
        id: id.into(),
        label: None,
        shape,
        anchor: Anchor {
            position,
            normal,
            axis,
        },
        width: size.0,
        height: size.1,
        pivot,
        texture: None,
        motion,
    }
}

/// Builds the scene; the seed picks the textures.
pub fn control_panel(seed: u64) -> Scene {
    let mut b = Builder {
        scene: TexturedScene::default(),
        mesh: Mesh::default(),
        texture_colours: Vec::new(),
    };
    let m = |dark: [f64; 3], light: [f64; 3], marks: f64| Material {
        dark,
        light,
        mark_density: marks,
    };
    let wood = b.texture(m([95.0, 60.0, 35.0], [205.0, 160.0, 105.0], 2.5), seed);
    let wall = b.texture(
        m([120.0, 125.0, 135.0], [225.0, 222.0, 210.0], 3.0),
        seed + 1,
    );
    let floor = b.texture(m([60.0, 60.0, 70.0], [160.0, 150.0, 140.0], 2.5), seed + 2);
    let body = b.texture(m([70.0, 80.0, 90.0], [175.0, 185.0, 195.0], 4.0), seed + 3);
    let knob = b.texture(m([20.0, 20.0, 25.0], [120.0, 110.0, 100.0], 5.0), seed + 4);
    let red = b.texture(m([110.0, 15.0, 15.0], [240.0, 90.0, 70.0], 4.0), seed + 5);
    let door = b.texture(m([30.0, 60.0, 120.0], [120.0, 170.0, 230.0], 4.0), seed + 6);
    let ivory = b.texture(
        m([150.0, 145.0, 130.0], [250.0, 248.0, 235.0], 4.0),
        seed + 7,
    );
    let yellow = b.texture(m([150.0, 110.0, 10.0], [250.0, 220.0, 90.0], 4.0), seed + 8);

    // Room: floor, back and side walls, a table slab.
    b.quad(
        Vector3::new(-2.0, -2.5, -0.75),
        Vector3::new(4.0, 0.0, 0.0),
        Vector3::new(0.0, 3.5, 0.0),
        floor,
        0.8,
    );
    b.quad(
        Vector3::new(-2.0, 1.0, -0.75),
        Vector3::new(4.0, 0.0, 0.0),
        Vector3::new(0.0, 0.0, 2.5),
        wall,
        0.8,
    );
    b.quad(
        Vector3::new(-2.0, -2.5, -0.75),
        Vector3::new(0.0, 3.5, 0.0),
        Vector3::new(0.0, 0.0, 2.5),
        wall,
        0.8,
    );
    b.quad(
        Vector3::new(2.0, -2.5, -0.75),
        Vector3::new(0.0, 0.0, 2.5),
        Vector3::new(0.0, 3.5, 0.0),
        wall,
        0.8,
    );
    b.cuboid([-0.8, -0.55, -0.04], [0.8, 0.55, 0.0], wood, 0.4);

    // The panel body and what is on it.
    b.cuboid([-0.25, 0.05, 0.0], [0.25, 0.20, 0.30], body, 0.25);
    b.knob([-0.16, 0.22], 0.05, 0.025, 0.025, knob);
    b.knob([-0.07, 0.22], 0.05, 0.02, 0.02, knob);
    b.cuboid([0.055, 0.036, 0.205], [0.085, 0.05, 0.235], red, 0.05);
    b.cuboid([0.125, 0.036, 0.205], [0.155, 0.05, 0.235], red, 0.05);
    b.cuboid([0.03, 0.043, 0.04], [0.21, 0.05, 0.16], door, 0.15);
    b.cuboid([0.185, 0.033, 0.08], [0.195, 0.043, 0.12], yellow, 0.05);
    b.cuboid([0.25, 0.11, 0.12], [0.265, 0.13, 0.27], yellow, 0.05);
    // A row of eight keys on the table in front of the panel.
    for k in 0..8 {
        let x0 = -0.22 + 0.032 * f64::from(k);
        b.cuboid([x0, -0.10, 0.0], [x0 + 0.028, -0.02, 0.012], ivory, 0.08);
    }

    let front = [0.0, -1.0, 0.0];
    let instructions = Instructions::new(vec![
        element(
            "knob-left",
            Shape::Octagon,
            [-0.16, 0.025, 0.22],
            front,
            [1.0, 0.0, 0.0],
            (0.05, 0.05),
            Pivot::Centre,
            Motion::Continuous {
                start: ElementTransform::default(),
                end: transform([0.0; 3], [0.0, 0.0, 1.0], 90.0),
                duration_s: 1.5,
                repeat: Repeat::PingPong,
            },
        ),
        element(
            "knob-right",
            Shape::Circle,
            [-0.07, 0.03, 0.22],
            front,
            [1.0, 0.0, 0.0],
            (0.04, 0.04),
            Pivot::Centre,
            Motion::Continuous {
                start: ElementTransform::default(),
                end: transform([0.0; 3], [0.0, 0.0, 1.0], 360.0),
                duration_s: 3.0,
                repeat: Repeat::Loop,
            },
        ),
        element(
            "button",
            Shape::Circle,
            [0.07, 0.036, 0.22],
            front,
            [1.0, 0.0, 0.0],
            (0.03, 0.03),
            Pivot::Centre,
            Motion::None,
        ),
        element(
            "door",
            Shape::Rectangle,
            [0.12, 0.043, 0.10],
            front,
            [1.0, 0.0, 0.0],
            (0.18, 0.12),
            Pivot::Left,
            Motion::Continuous {
                start: ElementTransform::default(),
                end: transform([0.0; 3], [0.0, 1.0, 0.0], -70.0),
                duration_s: 2.0,
                repeat: Repeat::Once { hold_s: 1.0 },
            },
        ),
        element(
            "keys",
            Shape::Rectangle,
            [-0.206, -0.06, 0.012],
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0],
            (0.026, 0.07),
            Pivot::Centre,
            Motion::Steps {
                steps: [0, 2, 4, 2, 7]
                    .iter()
                    .map(|&k| Step {
                        transform: transform(
                            [0.032 * f64::from(k), 0.0, 0.0],
                            [0.0, 0.0, 1.0],
                            0.0,
                        ),
                        hold_s: 0.6,
                    })
                    .collect(),
                pulse: Some(Pulse {
                    scale: 1.2,
                    duration_s: 0.2,
                }),
            },
        ),
    ]);
    Scene {
        geometry: b.scene,
        mesh: b.mesh,
        instructions,
        // The table slab with 1 mm of margin, up past the panel's top.
        focus: [[-0.801, -0.551, -0.041], [0.801, 0.551, 0.301]],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_is_valid_and_its_instructions_validate() {
        let scene = control_panel(1);
        scene.mesh.validate().unwrap();
        assert_eq!(scene.mesh.triangles.len(), scene.geometry.triangles.len());
        scene.instructions.validate("scene").unwrap();
        assert!(scene.geometry.textures.len() >= 9);
    }
}
