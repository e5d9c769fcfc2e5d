//! A shard's partial results: `instances.csv` and `shard.json` with the content hashes
//! that [`crate::analysis::shards::read_shards`] checks before merging.

use super::{io_error, ReportError};
use crate::analysis::montecarlo::{self, Row};
use crate::analysis::shards::{ShardMeta, INSTANCES_CSV, SHARD_JSON};
use crate::study::uncertainty::MonteCarlo;
use std::path::Path;

/// Writes shard `meta` (its rows `rows`) into `dir`, a prepared report directory's
/// staging path.
pub fn write_shard(dir: &Path, mc: &MonteCarlo, rows: &[Row], meta: ShardMeta) -> Result<(), ReportError> {
    let csv = dir.join(INSTANCES_CSV);
    montecarlo::write_csv(&csv, mc, rows)?;
    let bytes = std::fs::read(&csv).map_err(io_error(&csv))?;
    let meta = meta.with_rows(&bytes);
    let path = dir.join(SHARD_JSON);
    let text = serde_json::to_string_pretty(&meta).map_err(|e| ReportError::Results {
        message: format!("shard.json cannot be serialised: {e}"),
    })?;
    std::fs::write(&path, text).map_err(io_error(&path))
}
