//! Image features shared by the SLAM plugins and the oracle: FAST corners, patch matching by
//! zero-mean SSD, the search along an epipolar curve, and two-view triangulation.
pub mod epipolar;
pub mod fast;
pub mod patch;
pub mod triangulate;
