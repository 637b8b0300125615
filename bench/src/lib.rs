//! Benchmarks of the STEM stack; see `benches/`.

pub mod soak;
