//! File formats that are not recordings by themselves: PLY and PCD point clouds and meshes,
//! 16-bit PNG depth.
