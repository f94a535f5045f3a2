//! Table-driven config tests: every `config-cases/valid-*.toml` resolves and passes the
#![allow(clippy::unwrap_used, clippy::expect_used)]
//! checks a run makes before writing; every `invalid-*.toml` fails with each message its
//! `# error:` header lines name.
mod support;

use std::path::{Path, PathBuf};

use remar::{
    config::{self, Source},
    loader::Registry,
    pipeline,
};

fn cases(prefix: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("config-cases");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_str().unwrap().starts_with(prefix))
        .collect();
    files.sort();
    assert!(
        !files.is_empty(),
        "no {prefix}*.toml cases in {}",
        dir.display()
    );
    files
}

fn registry() -> (tempfile::TempDir, Registry) {
    let dir = support::plugin_dir(&[
        ("remar-plugin-crosshair", "crosshair"),
        ("remar-testplugin-faulty", "faulty"),
    ]);
    let registry = Registry::discover(&[dir.path().to_path_buf()]);
    assert!(registry.failures.is_empty(), "{:?}", registry.failures);
    (dir, registry)
}

fn check(path: &Path, registry: &Registry) -> anyhow::Result<()> {
    let source = Source::file(path)?;
    let config = config::resolve(&source, &[], registry)?;
    pipeline::prepare(&config, registry)?;
    Ok(())
}

#[test]
fn valid_cases_resolve() {
    support::shared_dataset("tum_fr1_rpy_330_529");
    let (_dir, registry) = registry();
    for case in cases("valid-") {
        if let Err(e) = check(&case, &registry) {
            panic!("{} should be valid: {e:#}", case.display());
        }
    }
}

#[test]
fn invalid_cases_fail_with_their_messages() {
    support::shared_dataset("tum_fr1_rpy_330_529");
    let (_dir, registry) = registry();
    for case in cases("invalid-") {
        let text = std::fs::read_to_string(&case).unwrap();
        let expected: Vec<&str> = text
            .lines()
            .filter_map(|l| l.strip_prefix("# error: "))
            .collect();
        assert!(
            !expected.is_empty(),
            "{} has no `# error:` line",
            case.display()
        );
        let error = match check(&case, &registry) {
            Ok(()) => panic!("{} should be refused", case.display()),
            Err(e) => format!("{e:#}"),
        };
        for message in expected {
            assert!(
                error.contains(message),
                "{}:\n  expected: {message}\n  got: {error}",
                case.display()
            );
        }
    }
}

#[test]
fn set_overrides_any_key_and_values_are_toml() {
    let (_dir, registry) = registry();
    let source = Source::file(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("config-cases/valid-minimal-tum.toml"),
    )
    .unwrap();
    let sets = [
        "dataset.range=[5, 9]".to_string(),
        "pipeline.display=crosshair".to_string(),
        "display.crosshair.arm_px=3".to_string(),
        "output.dir=runs/elsewhere".to_string(),
    ];
    let config = config::resolve(&source, &sets, &registry).unwrap();
    assert_eq!(config.dataset.range, Some([5, 9]));
    let display = config.stage(remar_core::roles::Role::Display).unwrap();
    assert_eq!(display.plugin, "crosshair");
    assert_eq!(display.config_toml.trim(), "arm_px = 3");
    assert_eq!(config.output_dir, PathBuf::from("runs/elsewhere"));
    // The resolved text is what the run writes as config.toml, and it resolves again.
    let again = config::resolve(
        &Source {
            text: config.text.clone(),
            origin: "resolved".into(),
            base_dir: config.base_dir.clone(),
        },
        &[],
        &registry,
    )
    .unwrap();
    assert_eq!(again.dataset, config.dataset);
}

#[test]
fn an_error_from_a_set_value_names_the_assignment() {
    let (_dir, registry) = registry();
    let source = Source::file(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("config-cases/valid-minimal-tum.toml"),
    )
    .unwrap();
    let error = config::resolve(&source, &["pipeline.slam=ptam".to_string()], &registry)
        .unwrap_err()
        .to_string();
    assert!(
        error.starts_with("--set pipeline.slam=ptam: pipeline.slam: no slam plugin `ptam`"),
        "{error}"
    );
    let error = config::resolve(&source, &["dataset.kind".to_string()], &registry)
        .unwrap_err()
        .to_string();
    assert!(error.contains("expected dotted.key=value"), "{error}");
    let error = config::resolve(&source, &["dataset.kind.deeper=1".to_string()], &registry)
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("`dataset.kind` is a value, not a table"),
        "{error}"
    );
}
