//! SLAM plugin `ptam`.
pub mod five_point;
pub mod lie;
pub mod two_view;
