//! The library part of `stem-cli`: the parsers the `stem` binary shares with the tests (the
//! fuzz tests of `tests/tests/fuzz.rs` reach the process-graph parser through it).

pub mod graph;
