//! A plugin that claims this ABI version (1.0.0) but whose root module has another layout,
//! as a plugin built from a modified remar-core would. The layout check must refuse it.
#![allow(non_local_definitions)]
use abi_stable::{
    declare_root_module_statics, export_root_module, library::RootModule,
    prefix_type::PrefixTypeTrait, sabi_types::VersionStrings, std_types::RString, StableAbi,
};

#[repr(C)]
#[derive(StableAbi)]
#[sabi(kind(Prefix(prefix_ref = PluginModuleRef)))]
pub struct PluginModule {
    pub header: extern "C" fn() -> u64,
    #[sabi(last_prefix_field)]
    pub other: extern "C" fn() -> RString,
}

impl RootModule for PluginModuleRef {
    declare_root_module_statics! {PluginModuleRef}
    const BASE_NAME: &'static str = "remar_plugin";
    const NAME: &'static str = "remar plugin";
    const VERSION_STRINGS: VersionStrings = VersionStrings::new("1.0.0");
}

extern "C" fn header() -> u64 {
    panic!("the host ran code of a plugin whose layout it should have refused")
}

extern "C" fn other() -> RString {
    RString::new()
}

#[export_root_module]
pub fn root() -> PluginModuleRef {
    PluginModule { header, other }.leak_into_prefix()
}
