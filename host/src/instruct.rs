//! `remar instruct`: placing control elements on a run's model from the command line, until
//! the authoring app exists. A keyframe pixel's ray is cast onto the mesh; the hit is the
//! anchor, the surface normal its normal, the keyframe's image x axis its in-plane axis.
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use remar_core::{
    formats::{self, colmap, ply_read},
    instructions::{
        Anchor, ControlElement, ElementTransform, Instructions, Motion, Pivot, Pulse, Repeat,
        Shape, Step,
    },
    nalgebra::{Point2, Point3, Vector3},
    Camera, Mesh, Se3,
};

/// Where to place an element: a pixel of one of the run's keyframes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Placement {
    pub keyframe: u64,
    pub pixel: [f64; 2],
}

/// Comma-separated numbers, or `None` where one is not a number.
fn numbers(text: &str) -> Option<Vec<f64>> {
    text.split(',')
        .map(|c| c.trim().parse::<f64>().ok())
        .collect()
}

/// Parses `keyframe:ID:u,v`.
pub fn parse_at(text: &str) -> anyhow::Result<Placement> {
    let fail =
        || anyhow::anyhow!("--at {text:?}: expected keyframe:ID:u,v (pixel u, v of keyframe ID)");
    let mut parts = text.split(':');
    if parts.next() != Some("keyframe") {
        return Err(fail());
    }
    let keyframe = parts
        .next()
        .and_then(|id| id.parse().ok())
        .ok_or_else(fail)?;
    let pixel = parts.next().and_then(numbers).ok_or_else(fail)?;
    if parts.next().is_some() || pixel.len() != 2 || !pixel.iter().all(|v| v.is_finite()) {
        return Err(fail());
    }
    Ok(Placement {
        keyframe,
        pixel: [pixel[0], pixel[1]],
    })
}

/// How the new element looks and moves.
#[derive(Clone, Debug)]
pub struct AddOptions {
    pub id: Option<String>,
    pub label: Option<String>,
    pub shape: Shape,
    pub at: Placement,
    /// Width and height in map units; by default 8 % of the hit's distance from the camera.
    pub size: Option<[f64; 2]>,
    pub pivot: Pivot,
    pub motion: Motion,
}

/// Parses a shape name; a polygon takes its outline as `x,y;x,y;…` in the unit square.
pub fn parse_shape(name: &str, points: Option<&str>) -> anyhow::Result<Shape> {
    Ok(match name {
        "circle" => Shape::Circle,
        "octagon" => Shape::Octagon,
        "rectangle" => Shape::Rectangle,
        "polygon" => {
            let text = points
                .context("--shape polygon needs --points \"x,y;x,y;x,y…\" in (−0.5..0.5)²")?;
            let outline: Vec<[f64; 2]> = text
                .split(';')
                .map(|pair| match numbers(pair).as_deref() {
                    Some(&[x, y]) => Ok([x, y]),
                    _ => Err(anyhow::anyhow!("--points: {pair:?} is not x,y")),
                })
                .collect::<anyhow::Result<_>>()?;
            Shape::Polygon(outline)
        }
        other => bail!("--shape {other}: expected circle, octagon, rectangle or polygon"),
    })
}

pub fn parse_pivot(name: &str) -> anyhow::Result<Pivot> {
    Ok(match name {
        "centre" | "center" => Pivot::Centre,
        "top" => Pivot::Top,
        "bottom" => Pivot::Bottom,
        "left" => Pivot::Left,
        "right" => Pivot::Right,
        other => bail!("--pivot {other}: expected centre, top, bottom, left or right"),
    })
}

/// The motion flags, raw.
#[derive(Clone, Debug, Default)]
pub struct MotionFlags {
    pub rotate_deg: Option<f64>,
    /// x, y or z of the element's frame (z turns in the surface plane).
    pub axis: Option<String>,
    pub translate: Option<String>,
    pub duration_s: Option<f64>,
    /// ping-pong, loop, or once[:HOLD_S].
    pub repeat: Option<String>,
    /// `dx,dy,dz@hold_s;…`: steps along the element's axes, each held for its time.
    pub steps: Option<String>,
    pub pulse: Option<f64>,
}

fn parse_vector(flag: &str, text: &str) -> anyhow::Result<[f64; 3]> {
    let v = numbers(text).with_context(|| format!("{flag} {text:?}: expected x,y,z"))?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([x, y, z]),
        _ => bail!("{flag} {text:?}: expected three finite numbers x,y,z"),
    }
}

/// Parses `--size W` (a square) or `W,H`.
pub fn parse_size(text: &str) -> anyhow::Result<[f64; 2]> {
    match numbers(text).as_deref() {
        Some(&[w]) => Ok([w, w]),
        Some(&[w, h]) => Ok([w, h]),
        _ => bail!("--size {text:?}: expected W or W,H"),
    }
}

/// Builds the motion from its flags: steps, a continuous motion, or none.
pub fn parse_motion(flags: &MotionFlags) -> anyhow::Result<Motion> {
    let continuous = flags.rotate_deg.is_some() || flags.translate.is_some();
    if let Some(steps) = &flags.steps {
        if continuous {
            bail!("--steps cannot be combined with --rotate or --translate");
        }
        let steps = steps
            .split(';')
            .map(|step| {
                let (offset, hold) = step
                    .split_once('@')
                    .ok_or_else(|| anyhow::anyhow!("--steps: {step:?} is not dx,dy,dz@hold_s"))?;
                let hold_s: f64 = hold.trim().parse().map_err(|_| {
                    anyhow::anyhow!("--steps: hold {hold:?} is not a number of seconds")
                })?;
                Ok(Step {
                    transform: ElementTransform {
                        translation: parse_vector("--steps", offset)?,
                        ..ElementTransform::default()
                    },
                    hold_s,
                })
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        let pulse = flags.pulse.map(|scale| Pulse {
            scale,
            duration_s: 0.2,
        });
        return Ok(Motion::Steps { steps, pulse });
    }
    if !continuous {
        return Ok(Motion::None);
    }
    let axis = match flags.axis.as_deref().unwrap_or("z") {
        "x" => [1.0, 0.0, 0.0],
        "y" => [0.0, 1.0, 0.0],
        "z" => [0.0, 0.0, 1.0],
        other => bail!("--axis {other}: expected x, y or z (of the element's frame)"),
    };
    let repeat = match flags.repeat.as_deref().unwrap_or("ping-pong") {
        "ping-pong" => Repeat::PingPong,
        "loop" => Repeat::Loop,
        once if once == "once" || once.starts_with("once:") => {
            let hold_s = match once.strip_prefix("once:") {
                Some(hold) => hold.parse().map_err(|_| {
                    anyhow::anyhow!("--repeat {once}: the hold is not a number of seconds")
                })?,
                None => 1.0,
            };
            Repeat::Once { hold_s }
        }
        other => bail!("--repeat {other}: expected ping-pong, loop or once[:HOLD_S]"),
    };
    let translation = flags
        .translate
        .as_deref()
        .map(|t| parse_vector("--translate", t))
        .transpose()?
        .unwrap_or([0.0; 3]);
    Ok(Motion::Continuous {
        start: ElementTransform::default(),
        end: ElementTransform {
            translation,
            rotation_axis: axis,
            rotation_deg: flags.rotate_deg.unwrap_or(0.0),
        },
        duration_s: flags.duration_s.unwrap_or(1.5),
        repeat,
    })
}

fn instructions_path(run: &Path) -> PathBuf {
    run.join("instructions.json")
}

/// The run's instructions, or none yet.
pub fn load(run: &Path) -> anyhow::Result<Instructions> {
    let path = instructions_path(run);
    if !path.exists() {
        return Ok(Instructions::new(Vec::new()));
    }
    Ok(Instructions::read(&path)?)
}

fn save(run: &Path, instructions: &Instructions) -> anyhow::Result<()> {
    let path = instructions_path(run);
    instructions.validate(&path.display().to_string())?;
    formats::write_text(&path, &instructions.to_json())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The keyframe `id` of the run's map (`map/`, as COLMAP text): its camera and pose. Ids are
/// the SLAM keyframe ids, as in the image names `keyframe-ID.png`.
fn keyframe(run: &Path, id: u64) -> anyhow::Result<(Camera, Se3)> {
    let dir = run.join("map");
    let map = colmap::read_model(&dir, None)
        .with_context(|| format!("reading the run's map {}", dir.display()))?;
    let images = std::fs::read_to_string(dir.join("images.txt"))
        .with_context(|| format!("reading {}", dir.join("images.txt").display()))?;
    // Data lines come in pairs (image, then its points); the name ends the first.
    let names: Vec<String> = images
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .step_by(2)
        .map(|l| l.split_whitespace().skip(9).collect::<Vec<_>>().join(" "))
        .collect();
    let wanted = format!("keyframe-{id:06}.png");
    let index = names.iter().position(|n| *n == wanted).with_context(|| {
        format!(
            "keyframe {id} is not in {}; it has {}",
            dir.display(),
            names
                .iter()
                .filter_map(|n| n
                    .strip_prefix("keyframe-")?
                    .strip_suffix(".png")?
                    .parse::<u64>()
                    .ok())
                .map(|k| k.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        )
    })?;
    let keyframe = map
        .keyframes
        .get(index)
        .with_context(|| format!("{} lists fewer keyframes than names", dir.display()))?;
    Ok((keyframe.camera, keyframe.world_from_camera))
}

/// The nearest hit of a ray on the mesh: distance along the unit direction and the
/// triangle's unit normal.
pub fn cast(
    mesh: &Mesh,
    origin: &Point3<f64>,
    direction: &Vector3<f64>,
) -> Option<(f64, Vector3<f64>)> {
    let vertex = |i: u32| mesh.positions[i as usize].map(f64::from);
    let mut best: Option<(f64, Vector3<f64>)> = None;
    for t in mesh.triangles.iter() {
        let (a, b, c) = (
            Vector3::from(vertex(t[0])),
            Vector3::from(vertex(t[1])),
            Vector3::from(vertex(t[2])),
        );
        // Möller–Trumbore.
        let (e1, e2) = (b - a, c - a);
        let p = direction.cross(&e2);
        let det = e1.dot(&p);
        if det.abs() < 1e-15 {
            continue;
        }
        let s = origin.coords - a;
        let u = s.dot(&p) / det;
        let q = s.cross(&e1);
        let v = direction.dot(&q) / det;
        if u < 0.0 || v < 0.0 || u + v > 1.0 {
            continue;
        }
        let distance = e2.dot(&q) / det;
        if distance > 1e-9 && best.is_none_or(|(d, _)| distance < d) {
            best = Some((distance, e1.cross(&e2).normalize()));
        }
    }
    best
}

/// Places a new element on the run's mesh and adds it to the run's `instructions.json`.
pub fn add(run: &Path, options: &AddOptions) -> anyhow::Result<ControlElement> {
    let mut instructions = load(run)?;
    let (camera, world_from_camera) = keyframe(run, options.at.keyframe)?;
    let pixel = Point2::new(options.at.pixel[0], options.at.pixel[1]);
    if !camera.contains(&pixel) {
        bail!(
            "--at: pixel ({}, {}) is outside keyframe {}'s {}×{} image",
            pixel.x,
            pixel.y,
            options.at.keyframe,
            camera.width,
            camera.height
        );
    }
    let ray = camera.unproject(&pixel).with_context(|| {
        format!(
            "--at: the lens model cannot invert pixel ({}, {})",
            pixel.x, pixel.y
        )
    })?;
    let world_from_camera = world_from_camera.to_isometry();
    let origin = Point3::from(world_from_camera.translation.vector);
    let direction = (world_from_camera.rotation * ray).normalize();
    let mesh_path = run.join("mesh.ply");
    let mesh = ply_read::read_mesh(&mesh_path)
        .with_context(|| format!("reading the run's mesh {}", mesh_path.display()))?;
    let (distance, normal) = cast(&mesh, &origin, &direction).with_context(|| {
        format!(
            "--at: the ray of pixel ({}, {}) in keyframe {} meets no triangle of {}",
            pixel.x,
            pixel.y,
            options.at.keyframe,
            mesh_path.display()
        )
    })?;
    let hit = origin + direction * distance;
    // The normal out of the surface, towards the camera that saw it.
    let normal = if normal.dot(&direction) > 0.0 {
        -normal
    } else {
        normal
    };
    let image_right = world_from_camera.rotation * Vector3::x();
    let mut axis = image_right - normal * normal.dot(&image_right);
    if axis.norm() < 1e-6 {
        axis = normal.cross(&(world_from_camera.rotation * Vector3::y()));
    }
    let depth = (hit - origin).dot(&(world_from_camera.rotation * Vector3::z()));
    let [width, height] = options.size.unwrap_or([0.08 * depth, 0.08 * depth]);
    let id = options.id.clone().unwrap_or_else(|| {
        (1..)
            .map(|n| format!("element-{n}"))
            .find(|id| instructions.elements.iter().all(|e| e.id != *id))
            .unwrap_or_default()
    });
    let element = ControlElement {
        id,
        label: options.label.clone(),
        shape: options.shape.clone(),
        anchor: Anchor {
            position: hit.coords.into(),
            normal: normal.into(),
            axis: axis.normalize().into(),
        },
        width,
        height,
        pivot: options.pivot,
        texture: None,
        motion: options.motion.clone(),
    };
    instructions.elements.push(element.clone());
    save(run, &instructions)?;
    Ok(element)
}

/// One line per element: id, shape, anchor, size, motion.
pub fn list(run: &Path) -> anyhow::Result<String> {
    let instructions = load(run)?;
    let mut out = String::new();
    for e in &instructions.elements {
        let shape = match &e.shape {
            Shape::Circle => "circle".to_string(),
            Shape::Octagon => "octagon".to_string(),
            Shape::Rectangle => "rectangle".to_string(),
            Shape::Polygon(p) => format!("polygon({})", p.len()),
        };
        let motion = match &e.motion {
            Motion::None => "none".to_string(),
            Motion::Continuous {
                end,
                duration_s,
                repeat,
                ..
            } => format!(
                "continuous to {:.1}° / {:?} over {duration_s} s, {repeat:?}",
                end.rotation_deg, end.translation
            ),
            Motion::Steps { steps, pulse } => format!(
                "{} steps{}",
                steps.len(),
                if pulse.is_some() { " with pulse" } else { "" }
            ),
        };
        let p = e.anchor.position;
        out += &format!(
            "{:<16} {:<11} at ({:.4}, {:.4}, {:.4})  {:.4} × {:.4}  {}{}\n",
            e.id,
            shape,
            p[0],
            p[1],
            p[2],
            e.width,
            e.height,
            motion,
            if e.texture.is_some() {
                "  textured"
            } else {
                ""
            }
        );
    }
    Ok(out)
}

/// Removes the element `id` from the run's instructions.
pub fn remove(run: &Path, id: &str) -> anyhow::Result<()> {
    let mut instructions = load(run)?;
    let before = instructions.elements.len();
    instructions.elements.retain(|e| e.id != id);
    if instructions.elements.len() == before {
        bail!(
            "{}: no element {id:?}; it has {}",
            instructions_path(run).display(),
            instructions
                .elements
                .iter()
                .map(|e| e.id.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    save(run, &instructions)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placements_and_motions_parse_or_say_why_not() {
        assert_eq!(
            parse_at("keyframe:12:320.5,100").unwrap(),
            Placement {
                keyframe: 12,
                pixel: [320.5, 100.0]
            }
        );
        for bad in [
            "frame:1:2,3",
            "keyframe:x:1,2",
            "keyframe:1:2",
            "keyframe:1:2,3,4",
        ] {
            assert!(
                parse_at(bad)
                    .unwrap_err()
                    .to_string()
                    .contains("keyframe:ID:u,v"),
                "{bad}"
            );
        }
        let motion = parse_motion(&MotionFlags {
            rotate_deg: Some(90.0),
            repeat: Some("once:0.5".into()),
            ..MotionFlags::default()
        })
        .unwrap();
        assert!(
            matches!(motion, Motion::Continuous { repeat: Repeat::Once { hold_s }, .. } if hold_s == 0.5)
        );
        let steps = parse_motion(&MotionFlags {
            steps: Some("0,0,0@0.5;0.03,0,0@0.5".into()),
            pulse: Some(1.2),
            ..MotionFlags::default()
        })
        .unwrap();
        assert!(matches!(steps, Motion::Steps { ref steps, pulse: Some(_) } if steps.len() == 2));
        let error = parse_motion(&MotionFlags {
            rotate_deg: Some(1.0),
            axis: Some("w".into()),
            ..MotionFlags::default()
        })
        .unwrap_err()
        .to_string();
        assert!(error.contains("--axis w"), "{error}");
    }

    #[test]
    fn a_ray_hits_the_nearest_triangle() {
        let mesh = Mesh {
            positions: vec![
                [-1.0, -1.0, 2.0],
                [1.0, -1.0, 2.0],
                [0.0, 1.0, 2.0],
                [-1.0, -1.0, 1.0],
                [1.0, -1.0, 1.0],
                [0.0, 1.0, 1.0],
            ]
            .into(),
            triangles: vec![[0, 1, 2], [3, 4, 5]].into(),
            ..Mesh::default()
        };
        let (distance, normal) = cast(&mesh, &Point3::origin(), &Vector3::z()).unwrap();
        assert!((distance - 1.0).abs() < 1e-12);
        assert!((normal.z.abs() - 1.0).abs() < 1e-12);
        assert!(cast(&mesh, &Point3::origin(), &-Vector3::z()).is_none());
    }
}
