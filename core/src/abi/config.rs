//! A plugin's own config table: parsed strictly, so an unknown key is an error that names
//! the plugin, the key and the keys it knows, whatever the plugin author wrote.
use serde::{de::DeserializeOwned, Serialize};

use crate::error::PluginError;

/// The dotted keys of a TOML document (tables flattened: `a.b`).
pub fn toml_keys(text: &str) -> Vec<String> {
    fn walk(prefix: &str, table: &toml::Table, out: &mut Vec<String>) {
        for (key, value) in table {
            let dotted = if prefix.is_empty() {
                key.clone()
            } else {
                format!("{prefix}.{key}")
            };
            match value {
                toml::Value::Table(inner) => walk(&dotted, inner, out),
                _ => out.push(dotted),
            }
        }
    }
    let mut keys = Vec::new();
    if let Ok(table) = text.parse::<toml::Table>() {
        walk("", &table, &mut keys);
    }
    keys
}

/// Parses the plugin's table. Unknown keys are refused even when the config type would
/// ignore them; missing keys take the type's defaults where it has `#[serde(default)]`.
pub fn parse_plugin_config<C: DeserializeOwned + Serialize + Default>(
    text: &str,
    plugin_id: &str,
) -> Result<C, PluginError> {
    let mut unknown = Vec::new();
    let deserializer = toml::Deserializer::parse(text).map_err(|e| {
        PluginError::config(format!(
            "plugin `{plugin_id}`: its config is not valid TOML: {e}"
        ))
    })?;
    let parsed: Result<C, _> =
        serde_ignored::deserialize(deserializer, |path| unknown.push(path.to_string()));
    let known = toml::to_string(&C::default())
        .map(|t| toml_keys(&t))
        .unwrap_or_default();
    if let Some(key) = unknown.first() {
        return Err(PluginError::config(format!(
            "plugin `{plugin_id}`: unknown key `{key}`; known keys: {}",
            if known.is_empty() {
                "none".to_string()
            } else {
                known.join(", ")
            }
        )));
    }
    parsed.map_err(|e| {
        let message = e.to_string();
        let message = message.trim_end();
        PluginError::config(format!("plugin `{plugin_id}`: {message}"))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Serialize, Deserialize, Debug, PartialEq)]
    #[serde(default)]
    struct Options {
        threshold: f64,
        levels: u32,
    }

    impl Default for Options {
        fn default() -> Self {
            Options {
                threshold: 0.5,
                levels: 4,
            }
        }
    }

    #[test]
    fn missing_keys_take_defaults() {
        let options: Options = parse_plugin_config("levels = 3", "p").unwrap();
        assert_eq!(
            options,
            Options {
                threshold: 0.5,
                levels: 3
            }
        );
    }

    #[test]
    fn unknown_key_names_plugin_key_and_known_keys() {
        let error =
            parse_plugin_config::<Options>("levels = 3\nthreshhold = 1.0", "ptam").unwrap_err();
        let message = error.to_string();
        assert!(
            message.contains("`ptam`")
                && message.contains("`threshhold`")
                && message.contains("levels, threshold"),
            "{message}"
        );
    }

    #[test]
    fn wrong_type_is_a_config_error() {
        let error = parse_plugin_config::<Options>("levels = \"four\"", "ptam").unwrap_err();
        assert_eq!(error.kind, crate::error::ErrorKind::Config);
        assert!(error.message().contains("levels"), "{error}");
    }
}
