//! Pipeline config: TOML text, `--set` overrides applied, parsed into raw structs that deny
//! unknown keys, then validated against the plugins found. Errors name the key, its line,
//! and the allowed values.
use std::{
    collections::BTreeMap,
    path::{Path, PathBuf},
};

use remar_core::{
    dataset::DatasetSpec,
    filters::{validate_chain, FilterSpec},
    roles::{Role, SlamCommand},
};
use serde::Deserialize;
use toml::Spanned;

use crate::loader::Registry;

/// The config `remar run` uses when given none.
pub const DEFAULT_CONFIG: &str = include_str!("default.toml");

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {message}")]
    Read { path: String, message: String },
    #[error("{origin}: {message}")]
    Toml { origin: String, message: String },
    #[error("--set {assignment}: {message}")]
    Set { assignment: String, message: String },
    #[error("{origin}: line {line}: {key}: {message}")]
    Invalid {
        origin: String,
        line: usize,
        key: String,
        message: String,
    },
    #[error("{origin}: {message}")]
    Missing { origin: String, message: String },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    dataset: Option<DatasetSpec>,
    pipeline: Option<RawPipeline>,
    slam: Option<BTreeMap<Spanned<String>, toml::Value>>,
    reconstruction: Option<BTreeMap<Spanned<String>, toml::Value>>,
    ibr: Option<BTreeMap<Spanned<String>, toml::Value>>,
    display: Option<BTreeMap<Spanned<String>, toml::Value>>,
    filters: Option<RawFilters>,
    instructions: Option<RawInstructions>,
    output: Option<RawOutput>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFilters {
    chain: Vec<FilterSpec>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPipeline {
    slam: Option<Spanned<String>>,
    reconstruction: Option<Spanned<String>>,
    ibr: Option<Spanned<String>>,
    display: Option<Spanned<String>>,
    measure_update: Option<bool>,
    /// Write the SLAM plugin's own map to `OUTPUT/slam-map` once the sequence has ended
    /// (`OUTPUT/map` is the COLMAP export every run writes).
    save_map: Option<Spanned<bool>>,
    /// Load a map saved by an earlier run before the first frame; tracking relocalises into
    /// it, so elements authored on that run's model show in this one.
    load_map: Option<Spanned<PathBuf>>,
    /// Commands for the SLAM plugin, each given just before the frame it names is tracked,
    /// as a user's keys give them live (PTAM's space bar: `initialise-first`, then
    /// `initialise-second`).
    commands: Option<Vec<Spanned<RawCommand>>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCommand {
    /// The frame's index in the dataset (as `dataset.range` counts).
    frame: u64,
    command: Spanned<String>,
}

/// The commands a config may give; `finish` is the host's own, at the end of the sequence.
const CONFIG_COMMANDS: [SlamCommand; 3] = [
    SlamCommand::InitialiseFirst,
    SlamCommand::InitialiseSecond,
    SlamCommand::Reset,
];

/// A SLAM command given just before the frame with index `frame` is tracked.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameCommand {
    pub frame: u64,
    pub command: SlamCommand,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawInstructions {
    /// Elements authored in the SLAM frame; without it, the dataset's reference elements.
    file: Option<Spanned<PathBuf>>,
    /// Give elements without a texture one cut from the model (needs the IBR stage).
    texture: Option<bool>,
    /// Texels along an element's longer side.
    texture_px: Option<u32>,
    /// Tint: factor on red, and on green and blue.
    red_gain: Option<f64>,
    other_gain: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOutput {
    dir: Option<PathBuf>,
    /// Write the tracker's features per frame: `features.csv` and `features/NNNNNN.png`.
    features: Option<Spanned<bool>>,
}

/// A stage's plugin and its config table as TOML text.
#[derive(Clone, Debug, PartialEq)]
pub struct StageChoice {
    pub plugin: String,
    pub config_toml: String,
}

/// A config that parsed and whose plugins exist.
#[derive(Clone, Debug)]
pub struct Config {
    /// The resolved TOML text (overrides applied), written to the run's `config.toml`.
    pub text: String,
    /// Folder relative paths are taken from.
    pub base_dir: PathBuf,
    pub dataset: DatasetSpec,
    pub stages: BTreeMap<Role, StageChoice>,
    pub instructions: Option<PathBuf>,
    /// How elements get their textures from the model; `None` with `texture = false`.
    pub element_textures: Option<remar_core::element_texture::TextureOptions>,
    /// The point filters run before reconstruction.
    pub filters: Vec<FilterSpec>,
    pub output_dir: PathBuf,
    /// Also time the reconstruction's `update` from an earlier snapshot (the map without
    /// its newest 5 % of points) against the full build (`pipeline.measure_update`).
    pub measure_update: bool,
    /// `pipeline.save_map`: the SLAM plugin's map is written to `OUTPUT/slam-map`.
    pub save_map: bool,
    /// `pipeline.load_map`: a saved map the SLAM plugin starts from (resolved path).
    pub load_map: Option<PathBuf>,
    /// `pipeline.commands`, in the order they are given (by frame, then as listed).
    pub commands: Vec<FrameCommand>,
    /// `output.features`: the tracker's features per frame are written.
    pub write_features: bool,
}

impl Config {
    pub fn stage(&self, role: Role) -> Option<&StageChoice> {
        self.stages.get(&role)
    }
}

/// Where config text came from: a file (its folder is the base for relative paths) or the
/// built-in default (the working directory is).
pub struct Source {
    pub text: String,
    pub origin: String,
    pub base_dir: PathBuf,
}

impl Source {
    pub fn file(path: &Path) -> Result<Source, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError::Read {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Ok(Source {
            text,
            origin: path.display().to_string(),
            base_dir,
        })
    }

    pub fn default_config() -> Source {
        Source {
            text: DEFAULT_CONFIG.to_string(),
            origin: "the built-in default config".into(),
            base_dir: PathBuf::new(),
        }
    }
}

/// Applies `dotted.key=value` overrides. Values are TOML (`3`, `true`, `[0, 10]`,
/// `"text"`); a value that does not parse as TOML is taken as a string.
pub fn apply_overrides(
    text: &str,
    origin: &str,
    assignments: &[String],
) -> Result<String, ConfigError> {
    let mut document: toml_edit::DocumentMut =
        text.parse()
            .map_err(|e: toml_edit::TomlError| ConfigError::Toml {
                origin: origin.to_string(),
                message: e.to_string(),
            })?;
    for assignment in assignments {
        let fail = |message: String| ConfigError::Set {
            assignment: assignment.clone(),
            message,
        };
        let (key, raw_value) = assignment
            .split_once('=')
            .ok_or_else(|| fail("expected dotted.key=value".into()))?;
        let parts: Vec<&str> = key.trim().split('.').map(str::trim).collect();
        if parts.iter().any(|p| p.is_empty()) {
            return Err(fail(format!("`{key}` is not a dotted key")));
        }
        let value: toml_edit::Value = raw_value
            .trim()
            .parse()
            .unwrap_or_else(|_| toml_edit::Value::from(raw_value.trim().to_string()));
        let (last, tables) = parts.split_last().ok_or_else(|| fail("empty key".into()))?;
        let mut table = document.as_table_mut();
        for (depth, part) in tables.iter().enumerate() {
            let item = table.entry(part).or_insert_with(|| {
                let mut t = toml_edit::Table::new();
                t.set_implicit(true);
                toml_edit::Item::Table(t)
            });
            if let Some(inline) = item.as_inline_table().cloned() {
                *item = toml_edit::Item::Table(inline.into_table());
            }
            table = item.as_table_mut().ok_or_else(|| {
                fail(format!(
                    "`{}` is a value, not a table",
                    parts[..=depth].join(".")
                ))
            })?;
        }
        table.insert(last, toml_edit::Item::Value(value));
    }
    Ok(document.to_string())
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// Parses and validates a config against the plugins in `registry`.
pub fn resolve(
    source: &Source,
    assignments: &[String],
    registry: &Registry,
) -> Result<Config, ConfigError> {
    let text = apply_overrides(&source.text, &source.origin, assignments)?;
    let origin = if assignments.is_empty() {
        source.origin.clone()
    } else {
        format!("{} (after --set)", source.origin)
    };
    let raw: RawConfig = toml::from_str(&text).map_err(|e| ConfigError::Toml {
        origin: origin.clone(),
        message: e.to_string().trim_end().to_string(),
    })?;
    // A value that came from --set is reported as that assignment, not as a line of text
    // the user never wrote.
    let invalid = |span: std::ops::Range<usize>, key: String, message: String| {
        let assignment = assignments.iter().rev().find(|a| {
            a.split_once('=').is_some_and(|(k, _)| {
                let k = k.trim();
                k == key || key.starts_with(&format!("{k}.")) || k.starts_with(&format!("{key}."))
            })
        });
        match assignment {
            Some(assignment) => ConfigError::Set {
                assignment: assignment.clone(),
                message: format!("{key}: {message}"),
            },
            None => ConfigError::Invalid {
                origin: origin.clone(),
                line: line_of(&text, span.start),
                key,
                message,
            },
        }
    };

    let dataset = raw.dataset.ok_or_else(|| ConfigError::Missing {
        origin: origin.clone(),
        message: "no [dataset] table; say which data to run on (kind = \"tum\" | \"euroc\" | \"kitti\" | \"images\" | \"video\" | \"camera\")".into(),
    })?;

    let pipeline = raw.pipeline.unwrap_or_default();
    let measure_update = pipeline.measure_update.unwrap_or(false);
    let map_keys = [
        pipeline
            .save_map
            .as_ref()
            .filter(|s| *s.get_ref())
            .map(|s| ("pipeline.save_map", s.span())),
        pipeline
            .load_map
            .as_ref()
            .map(|l| ("pipeline.load_map", l.span())),
    ];
    let features_key = raw
        .output
        .as_ref()
        .and_then(|o| o.features.as_ref())
        .filter(|f| *f.get_ref())
        .map(|f| f.span());
    let save_map = pipeline.save_map.as_ref().is_some_and(|s| *s.get_ref());
    let load_map = pipeline.load_map.as_ref().map(|file| {
        let path = file.get_ref();
        if path.is_absolute() {
            path.clone()
        } else {
            source.base_dir.join(path)
        }
    });
    let tables = [
        (Role::Slam, pipeline.slam, raw.slam),
        (
            Role::Reconstruction,
            pipeline.reconstruction,
            raw.reconstruction,
        ),
        (Role::Ibr, pipeline.ibr, raw.ibr),
        (Role::Display, pipeline.display, raw.display),
    ];
    let mut stages = BTreeMap::new();
    for (role, choice, plugin_tables) in tables {
        let plugin_tables = plugin_tables.unwrap_or_default();
        // A table for a plugin that does not exist is a typo or a missing build: say so.
        for (id, value) in &plugin_tables {
            let key = format!("{role}.{}", id.get_ref());
            if !value.is_table() {
                return Err(invalid(
                    id.span(),
                    key,
                    "must be a table of that plugin's options".into(),
                ));
            }
            check_plugin(registry, role, id.get_ref()).map_err(|m| invalid(id.span(), key, m))?;
        }
        let Some(choice) = choice else { continue };
        let id = choice.get_ref().trim();
        if id == "none" || id.is_empty() {
            continue;
        }
        check_plugin(registry, role, id)
            .map_err(|m| invalid(choice.span(), format!("pipeline.{role}"), m))?;
        let table = plugin_tables
            .iter()
            .find(|(k, _)| k.get_ref() == id)
            .and_then(|(_, v)| v.as_table().cloned())
            .unwrap_or_default();
        let config_toml = toml::to_string(&table).unwrap_or_default();
        stages.insert(
            role,
            StageChoice {
                plugin: id.to_string(),
                config_toml,
            },
        );
    }

    // Saving or loading a map, and writing the tracked features, need a SLAM plugin that can.
    let needs = map_keys
        .into_iter()
        .flatten()
        .map(|(key, span)| (key, span, "map-save", "cannot save or load maps"))
        .chain(features_key.clone().map(|span| {
            (
                "output.features",
                span,
                "tracked-features",
                "gives no tracked features",
            )
        }));
    for (key, span, capability, cannot) in needs {
        let message = match stages.get(&Role::Slam) {
            None => Some("needs a SLAM plugin (pipeline.slam)".to_string()),
            Some(choice) => registry
                .find(&choice.plugin)
                .filter(|p| !p.capabilities.iter().any(|c| c == capability))
                .map(|_| {
                    format!(
                        "SLAM plugin `{}` {cannot} (it lacks the `{capability}` capability)",
                        choice.plugin
                    )
                }),
        };
        if let Some(message) = message {
            return Err(invalid(span, key.to_string(), message));
        }
    }

    let commands = commands(
        pipeline.commands.as_deref().unwrap_or_default(),
        stages.get(&Role::Slam),
        registry,
    )
    .map_err(|(span, key, message)| invalid(span, key, message))?;

    let element_textures =
        element_textures(raw.instructions.as_ref()).map_err(|message| ConfigError::Missing {
            origin: origin.clone(),
            message,
        })?;
    let instructions = raw.instructions.and_then(|i| i.file).map(|file| {
        let path = file.get_ref();
        if path.is_absolute() {
            path.clone()
        } else {
            source.base_dir.join(path)
        }
    });
    let write_features = features_key.is_some();
    let output_dir = raw
        .output
        .and_then(|o| o.dir)
        .unwrap_or_else(|| PathBuf::from("runs/latest"));
    let filters = raw
        .filters
        .map(|f| f.chain)
        .unwrap_or_else(FilterSpec::default_chain);
    validate_chain(&filters).map_err(|e| ConfigError::Missing {
        origin: origin.clone(),
        message: e.to_string(),
    })?;
    Ok(Config {
        text,
        base_dir: source.base_dir.clone(),
        dataset,
        stages,
        instructions,
        element_textures,
        filters,
        output_dir,
        measure_update,
        save_map,
        load_map,
        commands,
        write_features,
    })
}

/// `pipeline.commands` checked against the SLAM stage and put in the order they are given;
/// an error is the offending entry's span, key and what is wrong.
fn commands(
    raw: &[Spanned<RawCommand>],
    slam: Option<&StageChoice>,
    registry: &Registry,
) -> Result<Vec<FrameCommand>, (std::ops::Range<usize>, String, String)> {
    let mut commands = Vec::new();
    for (i, entry) in raw.iter().enumerate() {
        let key = format!("pipeline.commands[{i}]");
        let name = entry.get_ref().command.get_ref();
        let command = SlamCommand::from_key(name)
            .filter(|c| CONFIG_COMMANDS.contains(c))
            .ok_or_else(|| {
                let known: Vec<String> = CONFIG_COMMANDS
                    .iter()
                    .map(|c| format!("\"{}\"", c.key()))
                    .collect();
                (
                    entry.get_ref().command.span(),
                    format!("{key}.command"),
                    format!(
                        "unknown command {name:?}; expected one of {}",
                        known.join(", ")
                    ),
                )
            })?;
        let Some(slam) = slam else {
            return Err((
                entry.span(),
                key,
                "needs a SLAM plugin (pipeline.slam)".into(),
            ));
        };
        let manual = matches!(
            command,
            SlamCommand::InitialiseFirst | SlamCommand::InitialiseSecond
        );
        let lacks_manual_init = registry
            .find(&slam.plugin)
            .is_some_and(|p| !p.capabilities.iter().any(|c| c == "manual-init"));
        if manual && lacks_manual_init {
            return Err((
                entry.span(),
                key,
                format!(
                    "SLAM plugin `{}` cannot be initialised by hand (it lacks the `manual-init` capability)",
                    slam.plugin
                ),
            ));
        }
        commands.push((
            entry.span(),
            key,
            FrameCommand {
                frame: entry.get_ref().frame,
                command,
            },
        ));
    }
    commands.sort_by_key(|(_, _, c)| c.frame);
    // A second view needs a first one at an earlier frame, with no reset between.
    let mut first_at = None;
    for (span, key, c) in &commands {
        match c.command {
            SlamCommand::InitialiseFirst => first_at = Some(c.frame),
            SlamCommand::InitialiseSecond => {
                if first_at.is_none_or(|first| first >= c.frame) {
                    return Err((
                        span.clone(),
                        key.clone(),
                        format!(
                            "initialise-second at frame {} needs an initialise-first at an earlier frame",
                            c.frame
                        ),
                    ));
                }
                first_at = None;
            }
            _ => first_at = None,
        }
    }
    Ok(commands.into_iter().map(|(_, _, c)| c).collect())
}

/// The `[instructions]` texture keys, checked; defaults where they are left out.
fn element_textures(
    raw: Option<&RawInstructions>,
) -> Result<Option<remar_core::element_texture::TextureOptions>, String> {
    let mut options = remar_core::element_texture::TextureOptions::default();
    let Some(raw) = raw else {
        return Ok(Some(options));
    };
    if raw.texture == Some(false) {
        return Ok(None);
    }
    if let Some(size) = raw.texture_px {
        if !(8..=1024).contains(&size) {
            return Err(format!(
                "instructions.texture_px = {size} must lie in 8..=1024 texels"
            ));
        }
        options.size_px = size;
    }
    for (key, value, slot) in [
        ("red_gain", raw.red_gain, &mut options.red_gain),
        ("other_gain", raw.other_gain, &mut options.other_gain),
    ] {
        if let Some(value) = value {
            if !(value.is_finite() && (0.0..=8.0).contains(&value)) {
                return Err(format!("instructions.{key} = {value} must lie in 0..=8"));
            }
            *slot = value;
        }
    }
    Ok(Some(options))
}

/// Checks that `id` names a plugin of `role`; the message lists what was found instead.
fn check_plugin(registry: &Registry, role: Role, id: &str) -> Result<(), String> {
    match registry.find(id) {
        Some(plugin) if plugin.role == role => Ok(()),
        Some(plugin) => Err(format!(
            "plugin `{id}` is a {} plugin, not a {role} plugin",
            plugin.role
        )),
        None => {
            let found = registry.ids_for(role);
            let found = if found.is_empty() {
                "none".to_string()
            } else {
                found.join(", ")
            };
            let failures = if registry.failures.is_empty() {
                String::new()
            } else {
                format!(
                    "; {} libraries failed to load (see `remar plugins`)",
                    registry.failures.len()
                )
            };
            Err(format!(
                "no {role} plugin `{id}`; {role} plugins found: {found} (searched: {}){failures}; \
                 use \"none\" to skip the stage",
                registry.searched_text()
            ))
        }
    }
}
