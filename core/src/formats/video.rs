//! Writing frames as a video file through OpenCV (feature `opencv`): MJPEG in AVI, which
//! every OpenCV build can write, or MP4 where the build has an H.264/MPEG-4 encoder.
use std::path::Path;

use opencv::{
    core::{Mat, Size, Vec3b},
    imgproc,
    prelude::*,
    videoio::VideoWriter,
};

use crate::image::RgbImage;

#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    #[error("cannot write video {path}: {message}")]
    Write { path: String, message: String },
}

/// Writes the frames (all of one size) at `fps`; the container follows the extension
/// (`.avi` → MJPEG, `.mp4` → MPEG-4 part 2).
pub fn write_video<F: std::borrow::Borrow<RgbImage>>(
    path: &Path,
    frames: impl IntoIterator<Item = F>,
    fps: f64,
) -> Result<(), VideoError> {
    let shown = path.display().to_string();
    let fail = |message: String| VideoError::Write {
        path: shown.clone(),
        message,
    };
    let cv = |e: opencv::Error| fail(e.to_string());
    let codec = if path.extension().is_some_and(|e| e == "mp4") {
        ['m', 'p', '4', 'v']
    } else {
        ['M', 'J', 'P', 'G']
    };
    let fourcc = VideoWriter::fourcc(codec[0], codec[1], codec[2], codec[3]).map_err(cv)?;
    let mut writer: Option<(VideoWriter, (u32, u32))> = None;
    for frame in frames {
        let frame = frame.borrow();
        let size = (frame.width(), frame.height());
        if writer.is_none() {
            let w = VideoWriter::new(
                &shown,
                fourcc,
                fps,
                Size::new(size.0 as i32, size.1 as i32),
                true,
            )
            .map_err(cv)?;
            if !w.is_opened().map_err(cv)? {
                return Err(fail("OpenCV cannot open a writer for this file".into()));
            }
            writer = Some((w, size));
        }
        let Some((w, expected)) = writer.as_mut() else {
            continue;
        };
        if size != *expected {
            return Err(fail(format!(
                "frame is {}×{}, the video is {}×{}",
                size.0, size.1, expected.0, expected.1
            )));
        }
        let pixels: Vec<Vec3b> = frame
            .data()
            .iter()
            .map(|&[r, g, b]| Vec3b::from([r, g, b]))
            .collect();
        let rgb =
            Mat::new_rows_cols_with_data(size.1 as i32, size.0 as i32, &pixels).map_err(cv)?;
        let mut bgr = Mat::default();
        imgproc::cvt_color_def(&rgb, &mut bgr, imgproc::COLOR_RGB2BGR).map_err(cv)?;
        w.write(&bgr).map_err(cv)?;
    }
    match writer {
        Some((mut w, _)) => w.release().map_err(cv),
        None => Err(fail("no frames to write".into())),
    }
}
