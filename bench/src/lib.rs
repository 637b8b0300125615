//! Benchmarks of the STEM stack: the kernel benches in `benches/`, the MPC benchmark
//! (`bin/mpc.rs`), the transport floor ([`floor`], `bin/floor.rs`), the exports for the
//! peer comparison ([`peers`], `bin/export-peers.rs`, `peers/run.sh`), the soak ([`soak`])
//! and the free space's seeded random worlds ([`worlds`]).

pub mod floor;
pub mod peers;
pub mod soak;
pub mod worlds;

use serde::Serialize;

/// The machine a result comes from.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Machine {
    /// CPU model (`model name` of /proc/cpuinfo), `unknown` when unreadable.
    pub cpu: String,
    /// Logical CPUs available to this process.
    pub nproc: usize,
    /// Kernel release (/proc/sys/kernel/osrelease).
    pub kernel: String,
}

impl Machine {
    /// Reads the machine's description.
    pub fn detect() -> Self {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let nproc = std::thread::available_parallelism().map_or(1, |n| n.get());
        let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease")
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|_| "unknown".into());
        Self { cpu, nproc, kernel }
    }

    /// One line: `Intel(R) Xeon(R) Processor, 2 CPUs, Linux 6.1`.
    pub fn line(&self) -> String {
        format!("{}, {} CPUs, Linux {}", self.cpu, self.nproc, self.kernel)
    }
}
