//! Configuration, in two layers (the statime-linux shape):
//!
//! 1. [`file`]: the structs a TOML file (plus `LINEGATE__...` environment overrides) deserializes
//!    into, with `deny_unknown_fields` and one named default function per default;
//! 2. [`validated`]: the checked core structs the service runs on, built by [`Settings::load`],
//!    which refuses values out of range with the key and the reason.
//!
//! Environment overrides: `LINEGATE__MODBUS__LISTEN=0.0.0.0:502` sets `modbus.listen`. The
//! `config` crate lowercases keys and splits on the separator, hence `__` between levels.
//! Arrays of tables (`[[bus]]`, `[[bus.axis]]`) are set in the file, not from the environment.

pub mod file;
pub mod validated;

use std::collections::HashMap;
use std::path::Path;

pub use validated::{
    AxisSettings, BusKind, BusSettings, ControllerKind, GroupController, GroupSettings,
    HeaterControllerKind, HeaterSettings, Settings, WordOrder,
};

/// A configuration that cannot be used, with the key at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingsError {
    /// The file could not be read or parsed, or a value has the wrong type or name.
    #[error("{path}: {message}")]
    Load { path: String, message: String },
    /// A value is well-formed but not allowed.
    #[error("{path}: `{key}` {reason}")]
    Invalid {
        path: String,
        key: String,
        reason: String,
    },
}

impl Settings {
    /// Loads `path` with overrides from the process environment.
    pub fn load(path: &Path) -> Result<Self, SettingsError> {
        Self::load_with_env(path, None)
    }

    /// Loads `path` with overrides from `env` (variable name to value) instead of the process
    /// environment when given: tests use this, so they need no global state.
    pub fn load_with_env(
        path: &Path,
        env: Option<HashMap<String, String>>,
    ) -> Result<Self, SettingsError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| SettingsError::Load {
            path: shown.clone(),
            message: format!("cannot read the file: {e}"),
        })?;
        Self::from_toml_str(&text, &shown, env)
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml_str(
        text: &str,
        origin: &str,
        env: Option<HashMap<String, String>>,
    ) -> Result<Self, SettingsError> {
        let load_err = |e: config::ConfigError| SettingsError::Load {
            path: origin.to_string(),
            message: e.to_string(),
        };
        // Parse with the toml crate first: its errors carry the line and column.
        toml::from_str::<toml::Value>(text).map_err(|e| SettingsError::Load {
            path: origin.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let mut environment = config::Environment::with_prefix("LINEGATE")
            .prefix_separator("__")
            .separator("__")
            .try_parsing(true);
        if let Some(map) = env {
            environment = environment.source(Some(map.into_iter().collect()));
        }
        let raw: file::FileConfig = config::Config::builder()
            .add_source(config::File::from_str(text, config::FileFormat::Toml))
            .add_source(environment)
            .build()
            .map_err(load_err)?
            .try_deserialize()
            .map_err(load_err)?;
        Settings::try_from_file(raw).map_err(|(key, reason)| SettingsError::Invalid {
            path: origin.to_string(),
            key,
            reason,
        })
    }
}

#[cfg(test)]
mod tests;
