//! The plant and its safety audit.
