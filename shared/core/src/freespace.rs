//! Convex approximation of the free space from merged LiDAR readings (thesis 3.3).
