//! The stable plugin ABI: the roles' mirror traits (`#[sabi_trait]`), the root module every
//! plugin library exports, and the export macro.
//!
//! A plugin author implements a safe role trait from `crate::roles` and writes
//! `remar_core::export_plugin!(Slam, MySlam);`. The host loads the library by path;
//! abi_stable checks the ABI version and the root module's layout before any plugin code
//! runs. Every entry catches panics and returns them as `PluginError`s. The interface grows
//! only by appending fields to the prefix types.
mod adapters;
mod config;
pub mod handles;
mod mirror;

use abi_stable::{
    declare_root_module_statics,
    library::RootModule,
    sabi_types::VersionStrings,
    std_types::{RResult, RStr, RString, RVec},
    StableAbi,
};

pub use adapters::{
    default_config, display_module, ibr_module, reconstruction_module, slam_module,
};
pub use config::{parse_plugin_config, toml_keys};
pub use handles::{
    module_defaults, module_header, DisplayHandle, IbrHandle, ReconstructionHandle, SlamHandle,
};
pub use mirror::{
    FfiDisplay, FfiDisplayBox, FfiDisplay_TO, FfiIbr, FfiIbrBox, FfiIbr_TO, FfiReconstruction,
    FfiReconstructionBox, FfiReconstruction_TO, FfiSlam, FfiSlamBox, FfiSlam_TO,
};

use crate::{error::PluginError, roles::Role};

/// The ABI version of this interface. The major number changes when a change is not an
/// append; a host refuses plugins of another major version. Every appended method has a
/// default that answers for plugins built before it, so an append moves only the patch
/// number: abi_stable would refuse libraries of an older minor version. 1.0.1 appended
/// `executor` to the IBR and display traits, 1.0.2 `tracked_features` to the SLAM trait.
pub const ABI_VERSION: &str = crate::abi_version!();

/// The ABI version as a literal, for `concat!`.
#[macro_export]
macro_rules! abi_version {
    () => {
        "1.0.2"
    };
}

/// The name of the symbol abi_stable looks for (its mangled "root module loader").
#[doc(hidden)]
pub const ROOT_MODULE_SYMBOL: &str = "_1as_0lib_1header_0root_bmodule_bloader";

/// What a plugin says about itself, before it is asked for anything.
#[repr(C)]
#[derive(StableAbi, Clone, Debug, PartialEq)]
pub struct PluginHeader {
    pub id: RString,
    pub role: Role,
    pub version: RString,
    pub abi_version: RString,
    pub capabilities: RVec<RString>,
}

/// The root module of a plugin library.
#[repr(C)]
#[derive(StableAbi)]
#[sabi(kind(Prefix(prefix_ref = PluginModuleRef)))]
#[sabi(missing_field(panic))]
pub struct PluginModule {
    pub header: extern "C" fn() -> PluginHeader,
    /// The plugin's defaults as TOML text.
    pub default_config: extern "C" fn() -> RResult<RString, PluginError>,
    pub new_slam: extern "C" fn(config: RStr<'_>) -> RResult<FfiSlamBox, PluginError>,
    pub new_reconstruction:
        extern "C" fn(config: RStr<'_>) -> RResult<FfiReconstructionBox, PluginError>,
    pub new_ibr: extern "C" fn(config: RStr<'_>) -> RResult<FfiIbrBox, PluginError>,
    #[sabi(last_prefix_field)]
    pub new_display: extern "C" fn(config: RStr<'_>) -> RResult<FfiDisplayBox, PluginError>,
}

impl RootModule for PluginModuleRef {
    declare_root_module_statics! {PluginModuleRef}
    const BASE_NAME: &'static str = "remar_plugin";
    const NAME: &'static str = "remar plugin";
    const VERSION_STRINGS: VersionStrings = VersionStrings::new(ABI_VERSION);
}

/// Says who the plugin is; part of the safe `Plugin` trait's companion.
pub trait Describe {
    /// Plugin id as configs name it (`ptam`, `graphcut`).
    const ID: &'static str;
    /// The plugin's own version, usually `env!("CARGO_PKG_VERSION")`.
    const VERSION: &'static str;
    /// Capabilities such as `map-save`, `relocalise`, `gpu`, `bake`.
    const CAPABILITIES: &'static [&'static str] = &[];
}

/// Exports a plugin: `remar_core::export_plugin!(Slam, MySlam);` with `MySlam` implementing
/// `Describe` and the role's backend trait. The role is one of `Slam`, `Reconstruction`,
/// `Ibr`, `Display`.
#[macro_export]
macro_rules! export_plugin {
    ($role:ident, $backend:ty) => {
        // abi_stable's loader finds the library header under this symbol name; it is
        // checked against `ROOT_MODULE_SYMBOL` in remar-core's tests.
        #[no_mangle]
        #[allow(non_upper_case_globals)]
        pub static _1as_0lib_1header_0root_bmodule_bloader: $crate::abi_stable::library::LibHeader = {
            extern "C" fn remar_root_module() -> $crate::abi_stable::library::RootModuleResult {
                $crate::abi_stable::library::__call_root_module_loader(|| {
                    $crate::export_plugin!(@module $role, $backend)
                })
            }
            // SAFETY: the constructor returns a `PluginModuleRef`, the module type named here.
            unsafe {
                $crate::abi_stable::library::LibHeader::from_constructor::<$crate::abi::PluginModuleRef>(
                    remar_root_module,
                    $crate::abi_stable::library::CheckTypeLayout::Yes,
                )
            }
        };
    };
    (@module Slam, $backend:ty) => { $crate::abi::slam_module::<$backend>() };
    (@module Reconstruction, $backend:ty) => { $crate::abi::reconstruction_module::<$backend>() };
    (@module Ibr, $backend:ty) => { $crate::abi::ibr_module::<$backend>() };
    (@module Display, $backend:ty) => { $crate::abi::display_module::<$backend>() };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn symbol_name_is_the_one_abi_stable_looks_for() {
        assert_eq!(
            ROOT_MODULE_SYMBOL,
            abi_stable::library::ROOT_MODULE_LOADER_NAME
        );
    }
}
