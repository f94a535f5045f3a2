//! Control elements (DESIGN §7) as data, and their JSON file `remar-instructions/1`.
//!
//! Geometry is in the SLAM world frame. Each element has a local frame at its anchor:
//! x along `anchor.axis`, z along `anchor.normal` (out of the surface), y = z × x; widths
//! run along x, heights along y, and motion transforms are given in that frame.
use std::{collections::BTreeSet, path::Path};

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

pub const FORMAT: &str = "remar-instructions/1";

/// The JSON Schema of the instructions file, as committed in `core/schema/`.
pub const SCHEMA: &str = include_str!("../schema/instructions.schema.json");

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Instructions {
    /// Always "remar-instructions/1".
    pub format: String,
    pub elements: Vec<ControlElement>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ControlElement {
    /// Unique within the file, e.g. "oil-cap".
    pub id: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    pub shape: Shape,
    pub anchor: Anchor,
    /// Extent along the element's x axis, in map units (metres where the map is metric).
    pub width: f64,
    /// Extent along the element's y axis, in map units.
    pub height: f64,
    #[serde(default)]
    pub pivot: Pivot,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub texture: Option<ElementTexture>,
    #[serde(default)]
    pub motion: Motion,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Shape {
    Circle,
    /// A regular octagon, so that a rotation is visible.
    Octagon,
    Rectangle,
    /// A free-form outline in the element's unit square, (−0.5..0.5)², scaled by width and height.
    Polygon(Vec<[f64; 2]>),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Anchor {
    /// Point on the model, world frame.
    pub position: [f64; 3],
    /// Surface normal, pointing out of the object towards the viewer.
    pub normal: [f64; 3],
    /// In-plane x axis of the element (made orthogonal to the normal on use).
    pub axis: [f64; 3],
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Pivot {
    #[default]
    Centre,
    Top,
    Bottom,
    Left,
    Right,
}

/// The element's texture: a PNG cut from the model along the element's normal, tinted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ElementTexture {
    pub width: u32,
    pub height: u32,
    /// PNG bytes, base64 (standard alphabet, padded).
    pub png_base64: String,
    /// Factor applied to the red channel when the texture was made.
    pub red_gain: f64,
    /// Factor applied to green and blue.
    pub other_gain: f64,
}

/// A rigid motion in the element's local frame; rotations turn about the pivot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ElementTransform {
    /// Metres (map units) along the element's x, y, z.
    #[serde(default)]
    pub translation: [f64; 3],
    /// Axis in the element's frame; z turns in the surface plane.
    #[serde(default = "default_axis")]
    pub rotation_axis: [f64; 3],
    #[serde(default)]
    pub rotation_deg: f64,
}

fn default_axis() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}

impl Default for ElementTransform {
    fn default() -> Self {
        ElementTransform {
            translation: [0.0; 3],
            rotation_axis: default_axis(),
            rotation_deg: 0.0,
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Motion {
    /// The element only marks where to act.
    #[default]
    None,
    /// From `start` to `end` over `duration_s`: translation linear, rotation by slerp.
    Continuous {
        start: ElementTransform,
        end: ElementTransform,
        duration_s: f64,
        repeat: Repeat,
    },
    /// Each step held for its own time.
    Steps {
        steps: Vec<Step>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        pulse: Option<Pulse>,
    },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum Repeat {
    PingPong,
    Loop,
    /// Play once with an ease-out, then hold the end for `hold_s` seconds.
    Once {
        hold_s: f64,
    },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Step {
    pub transform: ElementTransform,
    pub hold_s: f64,
}

/// Grow to `scale`, then shrink back, over `duration_s` at the start of every step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Pulse {
    pub scale: f64,
    pub duration_s: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum InstructionsError {
    #[error("cannot read instructions {path}: {message}")]
    Read { path: String, message: String },
    #[error("{path}: line {line}, column {column}: {message}")]
    Parse {
        path: String,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{path}: format is {found:?}; this remar reads {expected:?}")]
    Format {
        path: String,
        found: String,
        expected: &'static str,
    },
    #[error("{path}: element {element:?}: {field}: {message}")]
    Invalid {
        path: String,
        element: String,
        field: String,
        message: String,
    },
}

impl Instructions {
    pub fn new(elements: Vec<ControlElement>) -> Self {
        Instructions {
            format: FORMAT.to_string(),
            elements,
        }
    }

    pub fn read(path: &Path) -> Result<Self, InstructionsError> {
        let text = std::fs::read_to_string(path).map_err(|e| InstructionsError::Read {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and validates; `origin` names the source in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, InstructionsError> {
        // The format is checked first, so a file of another version gets that message rather
        // than a field error from the layout it does not have.
        let raw: serde_json::Value =
            serde_json::from_str(text).map_err(|e| InstructionsError::Parse {
                path: origin.to_string(),
                line: e.line(),
                column: e.column(),
                message: e.to_string(),
            })?;
        let found = raw
            .get("format")
            .and_then(|f| f.as_str())
            .unwrap_or_default();
        if found != FORMAT {
            return Err(InstructionsError::Format {
                path: origin.to_string(),
                found: found.to_string(),
                expected: FORMAT,
            });
        }
        let instructions: Instructions =
            serde_json::from_str(text).map_err(|e| InstructionsError::Parse {
                path: origin.to_string(),
                line: e.line(),
                column: e.column(),
                message: element_context(text, &e),
            })?;
        instructions.validate(origin)?;
        Ok(instructions)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// The checks a schema cannot express: unique ids, positive sizes, usable directions,
    /// non-negative times.
    pub fn validate(&self, origin: &str) -> Result<(), InstructionsError> {
        let mut ids = BTreeSet::new();
        for element in &self.elements {
            let fail = |field: &str, message: String| InstructionsError::Invalid {
                path: origin.to_string(),
                element: element.id.clone(),
                field: field.to_string(),
                message,
            };
            if element.id.is_empty() {
                return Err(fail("id", "must not be empty".into()));
            }
            if !ids.insert(element.id.as_str()) {
                return Err(fail("id", "appears twice".into()));
            }
            for (field, value) in [("width", element.width), ("height", element.height)] {
                if !(value.is_finite() && value > 0.0) {
                    return Err(fail(field, format!("{value} must be a positive number")));
                }
            }
            let anchor = &element.anchor;
            if !anchor.position.iter().all(|v| v.is_finite()) {
                return Err(fail(
                    "anchor.position",
                    format!("{:?} must be finite", anchor.position),
                ));
            }
            let normal = nalgebra::Vector3::from(anchor.normal);
            let axis = nalgebra::Vector3::from(anchor.axis);
            if !(normal.norm() > 1e-9 && normal.norm().is_finite()) {
                return Err(fail(
                    "anchor.normal",
                    format!("{:?} must be a non-zero direction", anchor.normal),
                ));
            }
            if !(axis.norm().is_finite() && normal.normalize().cross(&axis).norm() > 1e-6) {
                return Err(fail(
                    "anchor.axis",
                    format!(
                        "{:?} must be a direction not parallel to the normal",
                        anchor.axis
                    ),
                ));
            }
            if let Shape::Polygon(points) = &element.shape {
                if points.len() < 3 {
                    return Err(fail(
                        "shape.polygon",
                        format!("needs at least 3 points, has {}", points.len()),
                    ));
                }
            }
            validate_motion(&element.motion).map_err(|(field, message)| fail(field, message))?;
        }
        Ok(())
    }
}

fn validate_motion(motion: &Motion) -> Result<(), (&'static str, String)> {
    let non_negative = |field: &'static str, value: f64| {
        if value.is_finite() && value >= 0.0 {
            Ok(())
        } else {
            Err((
                field,
                format!("{value} must be a duration of zero or more seconds"),
            ))
        }
    };
    match motion {
        Motion::None => Ok(()),
        Motion::Continuous {
            duration_s, repeat, ..
        } => {
            if !(duration_s.is_finite() && *duration_s > 0.0) {
                return Err((
                    "motion.duration_s",
                    format!("{duration_s} must be a positive number of seconds"),
                ));
            }
            if let Repeat::Once { hold_s } = repeat {
                non_negative("motion.repeat.once.hold_s", *hold_s)?;
            }
            Ok(())
        }
        Motion::Steps { steps, pulse } => {
            if steps.is_empty() {
                return Err(("motion.steps", "needs at least one step".into()));
            }
            for step in steps {
                non_negative("motion.steps[].hold_s", step.hold_s)?;
            }
            if let Some(pulse) = pulse {
                non_negative("motion.pulse.duration_s", pulse.duration_s)?;
                if !(pulse.scale.is_finite() && pulse.scale > 0.0) {
                    return Err((
                        "motion.pulse.scale",
                        format!("{} must be positive", pulse.scale),
                    ));
                }
            }
            Ok(())
        }
    }
}

/// serde reports a bad field without saying in which element; name the element whose `id`
/// comes last before the error's position.
fn element_context(text: &str, error: &serde_json::Error) -> String {
    let message = error.to_string();
    let end: usize = text
        .split_inclusive('\n')
        .take(error.line())
        .map(str::len)
        .sum();
    let before = &text[..end.min(text.len())];
    let id = before.rmatch_indices("\"id\"").find_map(|(at, _)| {
        let rest = before[at + 4..]
            .trim_start()
            .strip_prefix(':')?
            .trim_start()
            .strip_prefix('"')?;
        rest.split('"').next()
    });
    match id {
        Some(id) => format!("element {id:?}: {message}"),
        None => message,
    }
}

/// The schema generated from the types, for the test that keeps the committed file current.
pub fn generated_schema() -> String {
    let schema = schemars::schema_for!(Instructions);
    serde_json::to_string_pretty(&schema).unwrap_or_default() + "\n"
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> &'static str {
        r#"{
  "format": "remar-instructions/1",
  "elements": [
    {
      "id": "oil-cap",
      "shape": "circle",
      "anchor": { "position": [0.1, 0.0, 1.0], "normal": [0, 0, -1], "axis": [1, 0, 0] },
      "width": 0.05, "height": 0.05,
      "pivot": "centre",
      "motion": { "kind": "continuous",
                  "start": {}, "end": { "rotation_deg": 90 },
                  "duration_s": 1.5, "repeat": "ping_pong" }
    },
    {
      "id": "keys",
      "shape": { "polygon": [[-0.5, -0.5], [0.5, -0.5], [0.0, 0.5]] },
      "anchor": { "position": [0, 0, 1], "normal": [0, -1, 0], "axis": [1, 0, 0] },
      "width": 0.02, "height": 0.1,
      "motion": { "kind": "steps", "steps": [{ "transform": { "translation": [0.02, 0, 0] }, "hold_s": 0.5 }],
                  "pulse": { "scale": 1.2, "duration_s": 0.2 } }
    }
  ]
}"#
    }

    #[test]
    fn parses_and_round_trips() {
        let parsed = Instructions::parse(sample(), "sample.json").unwrap();
        assert_eq!(parsed.elements.len(), 2);
        assert_eq!(parsed.elements[0].pivot, Pivot::Centre);
        let again = Instructions::parse(&parsed.to_json(), "again").unwrap();
        assert_eq!(again, parsed);
    }

    fn error_of(text: &str) -> String {
        Instructions::parse(text, "f.json").unwrap_err().to_string()
    }

    #[test]
    fn unknown_format_version_is_refused() {
        let text = sample().replace("remar-instructions/1", "remar-instructions/9");
        let error = error_of(&text);
        assert!(
            error.contains("remar-instructions/9") && error.contains("remar-instructions/1"),
            "{error}"
        );
    }

    #[test]
    fn unknown_shape_names_the_field() {
        let text = sample().replace("\"circle\"", "\"triangle\"");
        let error = error_of(&text);
        assert!(
            error.contains("triangle") && error.contains("line"),
            "{error}"
        );
    }

    #[test]
    fn negative_duration_names_element_and_field() {
        let text = sample().replace("\"hold_s\": 0.5", "\"hold_s\": -1");
        let error = error_of(&text);
        assert!(
            error.contains("\"keys\"") && error.contains("hold_s"),
            "{error}"
        );
    }

    #[test]
    fn missing_anchor_is_refused() {
        let mut value: serde_json::Value = serde_json::from_str(sample()).unwrap();
        value["elements"][0]
            .as_object_mut()
            .unwrap()
            .remove("anchor");
        let error = error_of(&value.to_string());
        assert!(error.contains("anchor"), "{error}");
    }

    #[test]
    fn axis_parallel_to_normal_is_refused() {
        let text = sample().replace(
            "\"normal\": [0, 0, -1], \"axis\": [1, 0, 0]",
            "\"normal\": [0, 0, -1], \"axis\": [0, 0, 2]",
        );
        let error = error_of(&text);
        assert!(
            error.contains("oil-cap") && error.contains("anchor.axis"),
            "{error}"
        );
    }

    #[test]
    fn committed_schema_matches_the_types() {
        assert_eq!(SCHEMA, generated_schema(), "regenerate core/schema/instructions.schema.json: `remar schema > core/schema/instructions.schema.json`");
    }
}
