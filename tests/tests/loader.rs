//! The plugin loader against real libraries, including deliberately broken ones.
#![allow(clippy::unwrap_used, clippy::expect_used)]
mod support;

use remar::loader::{load_library, LoadError, Registry};
use remar_core::roles::Role;
use support::{library, plugin_dir, remar, text};

#[test]
fn example_plugin_loads_and_describes_itself() {
    let plugin = load_library(&library("remar-plugin-crosshair"))
        .expect("the README's example plugin loads");
    assert_eq!(
        (plugin.id.as_str(), plugin.role),
        ("crosshair", Role::Display)
    );
    assert_eq!(plugin.abi_version, remar_core::abi::ABI_VERSION);
    let defaults = remar_core::abi::module_defaults(plugin.module).unwrap();
    assert!(defaults.contains("arm_px = 8"), "{defaults}");
}

#[test]
fn other_abi_major_version_is_refused_naming_both_versions() {
    let error = load_library(&library("remar-testplugin-abi2"))
        .err()
        .expect("refused");
    assert!(matches!(error, LoadError::AbiVersion { .. }), "{error}");
    let message = error.to_string();
    assert!(
        message.contains("2.0.0")
            && message.contains(remar_core::abi::ABI_VERSION)
            && message.contains("rebuild"),
        "{message}"
    );
}

#[test]
fn changed_layout_is_refused() {
    let error = load_library(&library("remar-testplugin-layout"))
        .err()
        .expect("refused");
    assert!(matches!(error, LoadError::Layout { .. }), "{error}");
    assert!(error.to_string().contains("rebuild"), "{error}");
}

#[test]
fn library_that_is_not_a_plugin_is_refused() {
    let error = load_library(&library("remar-testplugin-notaplugin"))
        .err()
        .expect("refused");
    assert!(matches!(error, LoadError::NotAPlugin { .. }), "{error}");
}

#[test]
fn file_that_is_not_a_library_is_refused_with_its_path() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("libremar_plugin_text.so");
    std::fs::write(&path, "not an ELF file").unwrap();
    let error = load_library(&path).err().expect("refused").to_string();
    assert!(
        error.contains("libremar_plugin_text.so") && error.contains("cannot open"),
        "{error}"
    );
}

#[test]
fn discovery_loads_good_plugins_and_lists_every_failure() {
    let dir = plugin_dir(&[
        ("remar-testplugin-faulty", "faulty"),
        ("remar-testplugin-abi2", "future"),
        ("remar-testplugin-notaplugin", "stray"),
    ]);
    let registry = Registry::discover(&[dir.path().to_path_buf()]);
    assert_eq!(registry.ids_for(Role::Slam), vec!["faulty".to_string()]);
    assert_eq!(registry.failures.len(), 2, "{:?}", registry.failures);
}

#[test]
fn a_second_plugin_with_the_same_id_is_refused() {
    let first = plugin_dir(&[("remar-testplugin-faulty", "faulty")]);
    let second = plugin_dir(&[("remar-testplugin-faulty", "faulty_copy")]);
    let registry = Registry::discover(&[first.path().to_path_buf(), second.path().to_path_buf()]);
    assert_eq!(registry.plugins.len(), 1);
    assert!(
        registry.failures[0].reason.contains("already provided"),
        "{:?}",
        registry.failures
    );
}

#[test]
fn remar_plugins_lists_the_example_plugin_and_the_failures() {
    let dir = plugin_dir(&[
        ("remar-testplugin-abi2", "future"),
        ("remar-testplugin-faulty", "faulty"),
    ]);
    let output = remar(&["plugins", "--plugin-dir", dir.path().to_str().unwrap()]);
    let out = text(&output);
    assert!(output.status.success(), "{out}");
    assert!(
        out.contains("crosshair") && out.contains("display"),
        "{out}"
    );
    assert!(out.contains("faulty") && out.contains("test-only"), "{out}");
    assert!(out.contains("ABI 2.0.0"), "{out}");

    let defaults = remar(&["plugins", "--defaults", "crosshair"]);
    assert!(
        text(&defaults).contains("[display.crosshair]"),
        "{}",
        text(&defaults)
    );
}

#[test]
fn panicking_plugin_entry_becomes_an_error_and_the_host_exits_cleanly() {
    let dir = plugin_dir(&[("remar-testplugin-faulty", "faulty")]);
    let out = tempfile::tempdir().unwrap();
    let tum = support::shared_dataset("tum_fr1_rpy_330_529");
    let output = remar(&[
        "--plugin-dir",
        dir.path().to_str().unwrap(),
        "run",
        "--quiet",
        "--out",
        out.path().to_str().unwrap(),
        "--set",
        "dataset.kind=tum",
        "--set",
        &format!("dataset.path={}", tum.display()),
        "--set",
        "dataset.range=[0, 6]",
        "--set",
        "pipeline.slam=faulty",
        "--set",
        "slam.faulty.panic_at_frame=2",
    ]);
    // A stage error: exit 1 (not a crash: a crash would be a signal with no code).
    assert_eq!(output.status.code(), Some(1), "{}", text(&output));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.path().join("report.json")).unwrap())
            .unwrap();
    let errors = report["errors"].as_array().unwrap();
    assert_eq!(errors.len(), 1, "{errors:?}");
    assert_eq!(errors[0]["stage"], "slam");
    assert!(
        errors[0]["message"]
            .as_str()
            .unwrap()
            .contains("deliberate panic at frame 2"),
        "{errors:?}"
    );
    // The host kept reading the sequence after the plugin failed.
    assert_eq!(report["dataset"]["frames"], 6);
}

#[test]
fn panicking_constructor_is_an_error_before_any_output() {
    let dir = plugin_dir(&[("remar-testplugin-faulty", "faulty")]);
    let parent = tempfile::tempdir().unwrap();
    let out = parent.path().join("run");
    let tum = support::shared_dataset("tum_fr1_rpy_330_529");
    let output = remar(&[
        "--plugin-dir",
        dir.path().to_str().unwrap(),
        "run",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
        "--set",
        "dataset.kind=tum",
        "--set",
        &format!("dataset.path={}", tum.display()),
        "--set",
        "pipeline.slam=faulty",
        "--set",
        "slam.faulty.panic_in_new=true",
    ]);
    assert_eq!(output.status.code(), Some(2), "{}", text(&output));
    assert!(
        text(&output).contains("deliberate panic in the constructor"),
        "{}",
        text(&output)
    );
    assert!(
        !out.exists(),
        "nothing may be written when a plugin cannot start"
    );
}

#[test]
fn plugin_that_rejects_its_config_names_plugin_and_key() {
    let dir = plugin_dir(&[("remar-testplugin-faulty", "faulty")]);
    let tum = support::shared_dataset("tum_fr1_rpy_330_529");
    let out = tempfile::tempdir().unwrap();
    let base = [
        "--plugin-dir",
        dir.path().to_str().unwrap(),
        "run",
        "--quiet",
        "--out",
        out.path().to_str().unwrap(),
        "--set",
        "dataset.kind=tum",
    ];
    let path = format!("dataset.path={}", tum.display());
    let mut bad_value: Vec<&str> = base.to_vec();
    bad_value.extend([
        "--set",
        &path,
        "--set",
        "pipeline.slam=faulty",
        "--set",
        "slam.faulty.min_parallax_deg=-1",
    ]);
    let output = remar(&bad_value);
    assert_eq!(output.status.code(), Some(2));
    assert!(
        text(&output).contains("min_parallax_deg = -1 must be zero or more"),
        "{}",
        text(&output)
    );

    let mut unknown_key: Vec<&str> = base.to_vec();
    unknown_key.extend([
        "--set",
        &path,
        "--set",
        "pipeline.slam=faulty",
        "--set",
        "slam.faulty.min_paralax_deg=1",
    ]);
    let output = remar(&unknown_key);
    let out_text = text(&output);
    assert_eq!(output.status.code(), Some(2));
    assert!(
        out_text.contains("`faulty`")
            && out_text.contains("unknown key `min_paralax_deg`")
            && out_text.contains("min_parallax_deg"),
        "{out_text}"
    );
}
