//! Finding and loading plugin libraries: the search path of DESIGN §4 and an error for every
//! way a library can fail to be a usable plugin, naming the file and what to do.
use std::path::{Path, PathBuf};

use abi_stable::library::{lib_header_from_path, LibraryError, RootModule};
use remar_core::{
    abi::{module_header, PluginModuleRef, ABI_VERSION},
    roles::Role,
};

/// The environment variable listing extra plugin folders (`:`-separated).
pub const PLUGIN_PATH_VAR: &str = "REMAR_PLUGIN_PATH";

/// File names of plugin libraries start with this (after the platform's `lib`).
pub const FILE_STEM_PREFIX: &str = "remar_plugin_";

/// A plugin the host can use.
#[derive(Clone)]
pub struct LoadedPlugin {
    pub id: String,
    pub role: Role,
    pub version: String,
    pub abi_version: String,
    pub capabilities: Vec<String>,
    /// Where it was loaded from; `None` for an in-process module.
    pub path: Option<PathBuf>,
    pub module: PluginModuleRef,
}

impl LoadedPlugin {
    /// Describes a module, loaded or in-process, by asking its header.
    pub fn from_module(module: PluginModuleRef, path: Option<PathBuf>) -> Self {
        let header = module_header(module);
        LoadedPlugin {
            id: header.id.into_string(),
            role: header.role,
            version: header.version.into_string(),
            abi_version: header.abi_version.into_string(),
            capabilities: header
                .capabilities
                .into_iter()
                .map(|c| c.into_string())
                .collect(),
            path,
            module,
        }
    }

    pub fn location(&self) -> String {
        self.path
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "(in-process)".to_string())
    }
}

/// A library in a plugin folder that could not be used, and why.
#[derive(Clone, Debug)]
pub struct LoadFailure {
    pub path: PathBuf,
    pub reason: String,
}

#[derive(Clone, Default)]
pub struct Registry {
    pub plugins: Vec<LoadedPlugin>,
    pub failures: Vec<LoadFailure>,
    pub searched: Vec<PathBuf>,
}

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("{path}: cannot open it as a shared library: {message}")]
    Open { path: String, message: String },
    #[error("{path} is not a remar plugin: it exports no plugin root module")]
    NotAPlugin { path: String },
    #[error(
        "{path} was built against remar plugin ABI {found}, but this remar speaks ABI {expected}: \
         rebuild the plugin against remar-core with ABI {expected_major}.x (update its remar-core dependency, then cargo build --release)"
    )]
    AbiVersion {
        path: String,
        found: String,
        expected: String,
        expected_major: String,
    },
    #[error(
        "{path}: its plugin interface does not match this remar's (both say ABI {version}, but the types differ; \
         it was built from a different remar-core): rebuild it against this remar-core. \
         Layout report: run with RUST_LOG=remar=debug"
    )]
    Layout { path: String, version: String },
    #[error("{path}: the plugin failed while starting: {message}")]
    Init { path: String, message: String },
    #[error("{path}: plugin id `{id}` is already provided by {first}")]
    Duplicate {
        path: String,
        id: String,
        first: String,
    },
}

/// The folders to search, in order: `--plugin-dir` folders, then `REMAR_PLUGIN_PATH`, then
/// the folder of the running executable. Never the working directory or a dataset folder:
/// loading a library runs its code.
pub fn search_path(cli_dirs: &[PathBuf]) -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = cli_dirs.to_vec();
    if let Some(value) = std::env::var_os(PLUGIN_PATH_VAR) {
        dirs.extend(std::env::split_paths(&value).filter(|p| !p.as_os_str().is_empty()));
    }
    if let Some(exe_dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        dirs.push(exe_dir);
    }
    let mut unique = Vec::new();
    for dir in dirs {
        let key = dir.canonicalize().unwrap_or_else(|_| dir.clone());
        if !unique.iter().any(|(k, _): &(PathBuf, PathBuf)| *k == key) {
            unique.push((key, dir));
        }
    }
    unique.into_iter().map(|(_, d)| d).collect()
}

/// True for file names the platform gives a library built from a `remar-plugin-*` crate.
pub fn is_plugin_file_name(name: &str) -> bool {
    let stem = name
        .strip_prefix(std::env::consts::DLL_PREFIX)
        .unwrap_or(name);
    stem.starts_with(FILE_STEM_PREFIX) && name.ends_with(std::env::consts::DLL_SUFFIX)
}

/// Loads one library by path. The ABI version and the layout of the root module are checked
/// by abi_stable before any of the plugin's code runs.
pub fn load_library(path: &Path) -> Result<LoadedPlugin, LoadError> {
    let shown = path.display().to_string();
    let header = lib_header_from_path(path).map_err(|e| match e {
        LibraryError::OpenError { err, .. } => LoadError::Open {
            path: shown.clone(),
            message: err.to_string(),
        },
        LibraryError::GetSymbolError { .. } => LoadError::NotAPlugin {
            path: shown.clone(),
        },
        other => LoadError::Open {
            path: shown.clone(),
            message: other.to_string(),
        },
    })?;
    let module = header
        .init_root_module::<PluginModuleRef>()
        .map_err(|e| match e {
            LibraryError::IncompatibleVersionNumber {
                actual_version,
                expected_version,
                ..
            } => LoadError::AbiVersion {
                path: shown.clone(),
                found: actual_version.to_string(),
                expected: expected_version.to_string(),
                expected_major: expected_version.major.to_string(),
            },
            LibraryError::AbiInstability(details) => {
                tracing::debug!(target: "remar::loader", "layout mismatch in {shown}:\n{details}");
                LoadError::Layout {
                    path: shown.clone(),
                    version: PluginModuleRef::VERSION_STRINGS.version.to_string(),
                }
            }
            LibraryError::RootModule { err, .. } => LoadError::Init {
                path: shown.clone(),
                message: err.to_string(),
            },
            other => LoadError::Init {
                path: shown.clone(),
                message: other.to_string(),
            },
        })?;
    Ok(LoadedPlugin::from_module(module, Some(path.to_path_buf())))
}

impl Registry {
    /// Loads every plugin library in the folders, in order; the first plugin with an id wins.
    pub fn discover(dirs: &[PathBuf]) -> Registry {
        let mut registry = Registry {
            searched: dirs.to_vec(),
            ..Default::default()
        };
        for dir in dirs {
            let Ok(entries) = std::fs::read_dir(dir) else {
                continue;
            };
            let mut files: Vec<PathBuf> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.is_file()
                        && p.file_name()
                            .and_then(|n| n.to_str())
                            .is_some_and(is_plugin_file_name)
                })
                .collect();
            files.sort();
            for file in files {
                match load_library(&file) {
                    Ok(plugin) => registry.add(plugin),
                    Err(e) => registry.failures.push(LoadFailure {
                        path: file,
                        reason: e.to_string(),
                    }),
                }
            }
        }
        registry
    }

    /// Adds a plugin (a loaded one, or an in-process module in tests); a duplicate id is
    /// recorded as a failure.
    pub fn add(&mut self, plugin: LoadedPlugin) {
        if let Some(first) = self.plugins.iter().find(|p| p.id == plugin.id) {
            let error = LoadError::Duplicate {
                path: plugin.location(),
                id: plugin.id.clone(),
                first: first.location(),
            };
            self.failures.push(LoadFailure {
                path: plugin.path.clone().unwrap_or_default(),
                reason: error.to_string(),
            });
            return;
        }
        self.plugins.push(plugin);
    }

    pub fn find(&self, id: &str) -> Option<&LoadedPlugin> {
        self.plugins.iter().find(|p| p.id == id)
    }

    pub fn ids_for(&self, role: Role) -> Vec<String> {
        self.plugins
            .iter()
            .filter(|p| p.role == role)
            .map(|p| p.id.clone())
            .collect()
    }

    pub fn searched_text(&self) -> String {
        if self.searched.is_empty() {
            return "no folders".to_string();
        }
        self.searched
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

/// The ABI this host speaks, for `remar --version` and `remar plugins`.
pub fn host_abi() -> &'static str {
    ABI_VERSION
}
