//! The error a plugin returns, the one error type that crosses the plugin boundary.
use abi_stable::{std_types::RString, StableAbi};

/// Why a plugin call failed.
#[repr(u8)]
#[derive(StableAbi, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ErrorKind {
    /// The plugin's config table was rejected (unknown key, bad value).
    Config,
    /// The input was unusable (degenerate geometry, wrong sizes, NaN).
    Input,
    /// The plugin does not have this capability.
    Unsupported,
    /// The plugin panicked; the panic was caught at the boundary.
    Panic,
    /// Any other failure inside the plugin.
    Internal,
}

impl ErrorKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorKind::Config => "config",
            ErrorKind::Input => "input",
            ErrorKind::Unsupported => "unsupported",
            ErrorKind::Panic => "panic",
            ErrorKind::Internal => "internal",
        }
    }
}

#[repr(C)]
#[derive(StableAbi, Clone, Debug, PartialEq, Eq)]
pub struct PluginError {
    pub kind: ErrorKind,
    pub message: RString,
}

impl PluginError {
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        PluginError {
            kind,
            message: RString::from(message.into()),
        }
    }

    pub fn config(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Config, message)
    }

    pub fn input(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Input, message)
    }

    pub fn unsupported(capability: &str) -> Self {
        Self::new(
            ErrorKind::Unsupported,
            format!("this plugin does not have the `{capability}` capability"),
        )
    }

    pub fn internal(message: impl Into<String>) -> Self {
        Self::new(ErrorKind::Internal, message)
    }

    pub fn message(&self) -> &str {
        self.message.as_str()
    }
}

impl std::fmt::Display for PluginError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} error: {}", self.kind.as_str(), self.message)
    }
}

impl std::error::Error for PluginError {}

/// Checks of option tables: each takes `(key, value)` pairs and refuses the first value out
/// of range with a config error naming the key and the value.
pub mod checks {
    use super::PluginError;

    fn each(
        fields: &[(&str, f64)],
        holds: impl Fn(f64) -> bool,
        requirement: &str,
    ) -> Result<(), PluginError> {
        match fields.iter().find(|(_, value)| !holds(*value)) {
            Some((name, value)) => Err(PluginError::config(format!(
                "{name} = {value} must {requirement}"
            ))),
            None => Ok(()),
        }
    }

    /// Finite and greater than zero.
    pub fn positive(fields: &[(&str, f64)]) -> Result<(), PluginError> {
        each(fields, |v| v.is_finite() && v > 0.0, "be a positive number")
    }

    /// Finite and zero or more.
    pub fn non_negative(fields: &[(&str, f64)]) -> Result<(), PluginError> {
        each(fields, |v| v.is_finite() && v >= 0.0, "be a number ≥ 0")
    }

    /// In [0, 1] (NaN is not).
    pub fn unit_interval(fields: &[(&str, f64)]) -> Result<(), PluginError> {
        each(fields, |v| (0.0..=1.0).contains(&v), "lie in [0, 1]")
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn the_first_value_out_of_range_is_named() {
            assert!(positive(&[("a", 1.0), ("b", 2.0)]).is_ok());
            let error = positive(&[("a", 1.0), ("b", 0.0), ("c", -1.0)]).unwrap_err();
            assert_eq!(error.message(), "b = 0 must be a positive number");
            let error = non_negative(&[("a", f64::NAN)]).unwrap_err();
            assert_eq!(error.message(), "a = NaN must be a number ≥ 0");
            assert!(non_negative(&[("a", 0.0)]).is_ok());
            let error = unit_interval(&[("a", 0.5), ("b", 1.5)]).unwrap_err();
            assert_eq!(error.message(), "b = 1.5 must lie in [0, 1]");
        }
    }
}
