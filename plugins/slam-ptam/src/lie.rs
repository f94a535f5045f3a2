//! Lie-group helpers PTAM uses; they live in `remar_core::lie` so that other backends
//! share them.
pub use remar_core::lie::{exp, log, project, Projection};
