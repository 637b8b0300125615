//! The control-oriented model (thesis 2.10-2.15).
