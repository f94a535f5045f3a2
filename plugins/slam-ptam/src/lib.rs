//! SLAM plugin `ptam`.
pub mod bundle;
pub mod five_point;
pub mod frame;
pub mod lie;
pub mod search;
pub mod two_view;
