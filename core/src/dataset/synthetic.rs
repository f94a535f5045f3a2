//! The synthetic scene as a dataset: frames rendered on demand, with depth and ground truth.
use std::sync::Arc;

use super::{
    Dataset, DatasetError, DatasetInfo, DatasetKind, DatasetSpec, FrameSource, SceneTruth,
};
use crate::{map::Frame, synthetic::SyntheticSequence};

struct SyntheticSource {
    sequence: Arc<SyntheticSequence>,
    next: usize,
    end: usize,
}

impl FrameSource for SyntheticSource {
    fn next_frame(&mut self) -> Option<Result<Frame, DatasetError>> {
        if self.next >= self.end {
            return None;
        }
        let frame = self.sequence.render(self.next);
        self.next += 1;
        Some(Ok(frame))
    }
}

pub(super) fn open(spec: &DatasetSpec) -> Result<Dataset, DatasetError> {
    let options = spec.synthetic.clone().unwrap_or_default();
    let sequence = SyntheticSequence::new(options).map_err(|message| DatasetError::Malformed {
        path: "dataset.synthetic".into(),
        message,
    })?;
    if let Some(path) = &spec.path {
        return Err(DatasetError::Malformed {
            path: "dataset.path".into(),
            message: format!("{} is not used by kind = \"synthetic\" (the scene is generated); did you mean another kind?", path.display()),
        });
    }
    if spec.camera.is_some() {
        return Err(DatasetError::Camera("the synthetic scene has its own camera: set synthetic.width, height and focal_px instead".into()));
    }
    let total = sequence.options.frames;
    let (start, requested_end) = spec.range.map_or((0, total), |[s, e]| (s, e));
    let end = requested_end.min(total);
    if start >= end {
        return Err(DatasetError::EmptyRange {
            start,
            end: requested_end,
            frames: total,
        });
    }
    let info = DatasetInfo {
        kind: DatasetKind::Synthetic,
        path: "synthetic".into(),
        camera: sequence.camera,
        frame_count: Some(end - start),
        timestamps: (start..end).map(|i| sequence.timestamp(i)).collect(),
        ground_truth: sequence.world_from_camera[start..end]
            .iter()
            .map(|p| Some(*p))
            .collect(),
        has_depth: true,
        truth: Some(Arc::new(SceneTruth {
            mesh: sequence.scene.mesh.clone(),
            instructions: sequence.scene.instructions.clone(),
            focus: Some(sequence.scene.focus),
        })),
    };
    let sequence = Arc::new(sequence);
    Ok(Dataset {
        info,
        source: Box::new(SyntheticSource {
            sequence,
            next: start,
            end,
        }),
    })
}
