//! LiDAR simulation (thesis 2.4).
