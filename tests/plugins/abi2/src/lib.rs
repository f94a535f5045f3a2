//! A plugin as a future remar-core 2 would build it: the same root module, ABI version
//! 2.0.0. The host must refuse it, naming both versions, before running any of its code.
#![allow(non_local_definitions)]
use abi_stable::{
    declare_root_module_statics, export_root_module, library::RootModule,
    prefix_type::PrefixTypeTrait, sabi_types::VersionStrings, std_types::RString, StableAbi,
};

#[repr(C)]
#[derive(StableAbi)]
#[sabi(kind(Prefix(prefix_ref = FutureModuleRef)))]
pub struct FutureModule {
    #[sabi(last_prefix_field)]
    pub greeting: extern "C" fn() -> RString,
}

impl RootModule for FutureModuleRef {
    declare_root_module_statics! {FutureModuleRef}
    const BASE_NAME: &'static str = "remar_plugin";
    const NAME: &'static str = "remar plugin";
    const VERSION_STRINGS: VersionStrings = VersionStrings::new("2.0.0");
}

extern "C" fn greeting() -> RString {
    panic!("the host ran code of a plugin it should have refused")
}

#[export_root_module]
pub fn root() -> FutureModuleRef {
    FutureModule { greeting }.leak_into_prefix()
}
