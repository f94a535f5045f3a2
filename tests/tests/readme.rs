//! The README's example plugin is the one the tests build and load, word for word.
#![allow(clippy::unwrap_used, clippy::expect_used)]

fn file(path: &str) -> String {
    let full = concat!(env!("CARGO_MANIFEST_DIR"), "/..").to_string() + "/" + path;
    std::fs::read_to_string(&full).unwrap_or_else(|e| panic!("{full}: {e}"))
}

#[test]
fn readme_shows_the_example_plugin_as_it_is() {
    let readme = file("README.md");
    for path in [
        "examples/plugin-crosshair/src/lib.rs",
        "examples/plugin-crosshair/Cargo.toml",
    ] {
        let source = file(path);
        assert!(
            readme.contains(source.trim_end()),
            "README.md does not show {path} as it is; paste the file in again"
        );
    }
}

#[test]
fn readme_names_the_test_command_ci_runs() {
    let readme = file("README.md");
    let ci = file(".ci/run");
    assert!(readme.contains("cargo test --workspace") && ci.contains("cargo test --workspace"));
}
