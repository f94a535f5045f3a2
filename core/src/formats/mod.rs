//! File formats: TUM trajectories, PLY point clouds and meshes, glTF binary models, COLMAP
//! models, and the atomic write every output goes through.
pub mod apng;
pub mod colmap;
pub mod glb;
pub mod ply;
pub mod ply_read;
pub mod tum;
#[cfg(feature = "opencv")]
pub mod video;

use std::{
    fs::File,
    io::{BufWriter, Write},
    path::Path,
};

/// Writes through a temporary file in the same folder and renames it over `path`, so a
/// failure never leaves a half-written file in place of a good one.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let name = path
        .file_name()
        .and_then(|n| n.to_str())
        .unwrap_or("output");
    let temporary = path.with_file_name(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let mut writer = BufWriter::new(File::create(&temporary)?);
        write(&mut writer)?;
        writer.flush()?;
        writer.get_ref().sync_all()?;
        drop(writer);
        std::fs::rename(&temporary, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&temporary);
    }
    result
}

/// Fills a folder through a sibling staging folder (`DIR.saving`) renamed over `dir` once
/// `fill` has succeeded, so a failed save never leaves half a folder in place of a good one.
/// `io_error` turns a file-system failure at a path into the caller's error.
pub fn write_dir_atomically<E>(
    dir: &Path,
    fill: impl FnOnce(&Path) -> Result<(), E>,
    io_error: impl Fn(&Path, std::io::Error) -> E,
) -> Result<(), E> {
    let staging = std::path::PathBuf::from(format!("{}.saving", dir.display()));
    if staging.exists() {
        std::fs::remove_dir_all(&staging).map_err(|e| io_error(&staging, e))?;
    }
    std::fs::create_dir_all(&staging).map_err(|e| io_error(&staging, e))?;
    if let Err(e) = fill(&staging) {
        let _ = std::fs::remove_dir_all(&staging);
        return Err(e);
    }
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(|e| io_error(dir, e))?;
    }
    std::fs::rename(&staging, dir).map_err(|e| io_error(dir, e))
}

/// Reads a JSON manifest whose `format` field must be `expected`. The format is checked
/// before the rest is parsed, so a file of another kind or version is named as such rather
/// than by its first unexpected field. Errors name the file.
pub fn read_manifest<T: serde::de::DeserializeOwned>(
    path: &Path,
    expected: &str,
) -> Result<T, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let value: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    match value.get("format").and_then(|f| f.as_str()) {
        Some(format) if format == expected => {}
        found => {
            return Err(format!(
                "{}: format {}, expected {expected:?}",
                path.display(),
                found.map_or("missing".to_string(), |f| format!("{f:?}"))
            ))
        }
    }
    serde_json::from_value(value).map_err(|e| format!("{}: {e}", path.display()))
}

/// A saved map's camera must be this session's: images and measurements are in it.
pub fn check_saved_camera(
    path: &Path,
    saved: &crate::Camera,
    session: &crate::Camera,
) -> Result<(), String> {
    if saved == session {
        return Ok(());
    }
    Err(format!(
        "{}: the map was made with camera {saved:?}, this session has {session:?}",
        path.display()
    ))
}

/// Reads a saved map's image, which must be the camera's size.
pub fn read_image_for(path: &Path, camera: &crate::Camera) -> Result<crate::RgbImage, String> {
    let image = crate::RgbImage::read(path).map_err(|e| e.to_string())?;
    if (image.width(), image.height()) != (camera.width, camera.height) {
        return Err(format!(
            "{}: {}×{}, the camera is {}×{}",
            path.display(),
            image.width(),
            image.height(),
            camera.width,
            camera.height
        ));
    }
    Ok(image)
}

/// Writes text atomically.
pub fn write_text(path: &Path, text: &str) -> std::io::Result<()> {
    write_atomically(path, |w| w.write_all(text.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_write_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.txt");
        write_text(&path, "good").unwrap();
        let failed = write_atomically(&path, |w| {
            w.write_all(b"half")?;
            Err(std::io::Error::other("disk on fire"))
        });
        assert!(failed.is_err());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "good");
        let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(leftovers.len(), 1, "temporary file left behind");
    }

    #[test]
    fn a_manifest_of_another_format_is_named_before_its_fields() {
        #[derive(serde::Deserialize, Debug)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct Manifest {
            format: String,
            count: u32,
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("manifest.json");
        std::fs::write(&path, r#"{"format": "x/1", "count": 3}"#).unwrap();
        assert_eq!(read_manifest::<Manifest>(&path, "x/1").unwrap().count, 3);
        std::fs::write(&path, r#"{"format": "y/2", "other": true}"#).unwrap();
        let error = read_manifest::<Manifest>(&path, "x/1").unwrap_err();
        assert!(
            error.contains("manifest.json: format \"y/2\", expected \"x/1\""),
            "{error}"
        );
        std::fs::write(&path, r#"{"count": 3}"#).unwrap();
        assert!(read_manifest::<Manifest>(&path, "x/1")
            .unwrap_err()
            .contains("format missing"));
    }

    #[test]
    fn failed_folder_write_keeps_the_old_folder() {
        let parent = tempfile::tempdir().unwrap();
        let dir = parent.path().join("map");
        let fill = |text: &'static str, fail: bool| {
            move |staging: &Path| -> std::io::Result<()> {
                std::fs::write(staging.join("manifest.json"), text)?;
                if fail {
                    return Err(std::io::Error::other("disk on fire"));
                }
                Ok(())
            }
        };
        write_dir_atomically(&dir, fill("good", false), |_, e| e).unwrap();
        assert!(write_dir_atomically(&dir, fill("half", true), |_, e| e).is_err());
        assert_eq!(
            std::fs::read_to_string(dir.join("manifest.json")).unwrap(),
            "good"
        );
        let leftovers: Vec<_> = std::fs::read_dir(parent.path()).unwrap().collect();
        assert_eq!(leftovers.len(), 1, "staging folder left behind");
        write_dir_atomically(&dir, fill("newer", false), |_, e| e).unwrap();
        assert_eq!(
            std::fs::read_to_string(dir.join("manifest.json")).unwrap(),
            "newer"
        );
    }
}
