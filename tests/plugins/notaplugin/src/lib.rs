//! An ordinary shared library with no plugin root module.

#[no_mangle]
pub extern "C" fn remar_not_a_plugin(x: u32) -> u32 {
    x.wrapping_mul(3)
}
