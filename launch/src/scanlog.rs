//! `scans.jsonl`: every LiDAR scan of a run, one JSON object per scan (`tick`, `sensor`,
//! `origin`, `range_max`, `ranges`), written by `stem sim --record-scans` and
//! `stem launch --record-scans`, read by `stem-lidar-replay` to play a run back in place of a
//! LiDAR.

use crate::CliError;
use serde::Serialize;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use stem_core::lidar::Scan;

/// One line of `scans.jsonl`.
#[derive(Serialize)]
struct Line<'a> {
    tick: u64,
    sensor: usize,
    origin: [f64; 2],
    range_max: f64,
    ranges: &'a [f64],
}

/// Appends scans to `DIR/scans.jsonl`.
pub struct ScanLog {
    file: BufWriter<File>,
    path: PathBuf,
}

impl ScanLog {
    /// Creates (truncates) `dir/scans.jsonl`.
    pub fn create(dir: &Path) -> Result<Self, CliError> {
        let path = dir.join("scans.jsonl");
        let file =
            File::create(&path).map_err(|e| CliError::Input(format!("{}: {e}", path.display())))?;
        Ok(Self {
            file: BufWriter::new(file),
            path,
        })
    }

    /// Writes one scan.
    pub fn write(&mut self, tick: u64, sensor: usize, scan: &Scan) -> Result<(), CliError> {
        let line = Line {
            tick,
            sensor,
            origin: [scan.origin.x, scan.origin.y],
            range_max: scan.range_max,
            ranges: &scan.ranges,
        };
        let text = serde_json::to_string(&line).map_err(|e| CliError::Internal(e.to_string()))?;
        writeln!(self.file, "{text}")
            .map_err(|e| CliError::Input(format!("{}: {e}", self.path.display())))
    }

    /// Flushes to the file.
    pub fn flush(&mut self) -> Result<(), CliError> {
        self.file
            .flush()
            .map_err(|e| CliError::Input(format!("{}: {e}", self.path.display())))
    }
}
