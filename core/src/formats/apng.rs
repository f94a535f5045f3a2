//! Animated PNG: a preview any browser plays, of frames of one size at a fixed rate.
use std::path::Path;

use crate::RgbImage;

#[derive(Debug, thiserror::Error)]
pub enum ApngError {
    #[error("{path}: an animation needs at least one frame")]
    Empty { path: String },
    #[error("{path}: frame {index} is {found}, the first is {expected}")]
    Size {
        path: String,
        index: usize,
        found: String,
        expected: String,
    },
    #[error("cannot write {path}: {message}")]
    Write { path: String, message: String },
}

/// Writes `frames`, shown `fps` times a second and looping, atomically.
pub fn write(path: &Path, frames: &[RgbImage], fps: u16) -> Result<(), ApngError> {
    let name = path.display().to_string();
    let Some(first) = frames.first() else {
        return Err(ApngError::Empty { path: name });
    };
    let (w, h) = (first.width(), first.height());
    for (index, frame) in frames.iter().enumerate() {
        if (frame.width(), frame.height()) != (w, h) {
            return Err(ApngError::Size {
                path: name,
                index,
                found: format!("{}×{}", frame.width(), frame.height()),
                expected: format!("{w}×{h}"),
            });
        }
    }
    let write_error = |e: png::EncodingError| std::io::Error::other(e.to_string());
    super::write_atomically(path, |out| {
        let mut encoder = png::Encoder::new(out, w, h);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        encoder
            .set_animated(frames.len() as u32, 0)
            .map_err(write_error)?;
        encoder
            .set_frame_delay(1, fps.max(1))
            .map_err(write_error)?;
        let mut writer = encoder.write_header().map_err(write_error)?;
        for frame in frames {
            let bytes: Vec<u8> = frame.data().iter().flatten().copied().collect();
            writer.write_image_data(&bytes).map_err(write_error)?;
        }
        writer.finish().map_err(write_error)
    })
    .map_err(|e| ApngError::Write {
        path: name.clone(),
        message: e.to_string(),
    })
}

/// Half the size by 2×2 averages (a preview need not be full size).
pub fn half_size(image: &RgbImage) -> RgbImage {
    let (w, h) = ((image.width() / 2).max(1), (image.height() / 2).max(1));
    let mut data = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0u32; 3];
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let p = image
                    .get(
                        (2 * x + dx).min(image.width() - 1),
                        (2 * y + dy).min(image.height() - 1),
                    )
                    .copied()
                    .unwrap_or([0; 3]);
                for c in 0..3 {
                    sum[c] += u32::from(p[c]);
                }
            }
            data.push(sum.map(|s| ((s + 2) / 4) as u8));
        }
    }
    RgbImage::from_vec(w, h, data).unwrap_or_else(|_| RgbImage::filled(w, h, [0; 3]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_come_back_in_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        let frames: Vec<RgbImage> = (0..3u8)
            .map(|i| RgbImage::filled(4, 2, [i * 50, 0, 0]))
            .collect();
        write(&path, &frames, 10).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        assert_eq!(
            reader.info().animation_control().map(|a| a.num_frames),
            Some(3)
        );
        let mut buffer = vec![0; reader.output_buffer_size().unwrap()];
        for i in 0..3u8 {
            reader.next_frame(&mut buffer).unwrap();
            assert_eq!(buffer[0], i * 50);
        }
        let error = write(
            &path,
            &[frames[0].clone(), RgbImage::filled(2, 2, [0; 3])],
            10,
        )
        .unwrap_err()
        .to_string();
        assert!(
            error.contains("frame 1") && error.contains("4×2"),
            "{error}"
        );
        assert_eq!(half_size(&frames[2]).get(1, 0), Some(&[100, 0, 0]));
    }
}
