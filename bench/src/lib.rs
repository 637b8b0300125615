//! Benchmarks of the STEM stack; see `benches/`.
