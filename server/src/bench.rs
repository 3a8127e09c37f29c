//! `relight bench`: benchmarks that print ratios measured side by side in one run.

use anyhow::Result;

/// Which benchmark.
#[derive(clap::Subcommand, Clone)]
pub enum Which {
    /// All of them.
    All,
}

/// Runs a benchmark.
pub fn run(_which: Which) -> Result<()> {
    Ok(())
}
