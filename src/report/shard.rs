//! A shard's partial results: `instances.csv` and `shard.json` with the content hashes
//! that [`crate::analysis::shards::read_shards`] checks before merging.

use super::{io_error, ReportError};
use crate::analysis::montecarlo::{self, Outcome};
use crate::analysis::shards::{ShardMeta, INSTANCES_CSV, SHARD_JSON};
use crate::model::trajectory::Setpoints;
use crate::study::uncertainty::MonteCarlo;
use crate::study::Study;
use std::path::Path;

/// Writes shard `shard` (`(K, N)`) of a run of `study`, whose rows and run record are
/// `outcome`, into `dir`, a prepared report directory's staging path. Returns the
/// shard's metadata as written to `shard.json`.
pub fn write_shard(
    dir: &Path,
    study: &Study,
    mc: &MonteCarlo,
    setpoints: &Setpoints,
    shard: (u64, u64),
    outcome: &Outcome,
) -> Result<ShardMeta, ReportError> {
    let meta = ShardMeta::new(study, mc, setpoints, shard, outcome.run.clone()).map_err(|e| {
        ReportError::Results {
            message: e.to_string(),
        }
    })?;
    let csv = dir.join(INSTANCES_CSV);
    montecarlo::write_csv(&csv, study, mc, &outcome.rows)?;
    let bytes = std::fs::read(&csv).map_err(io_error(&csv))?;
    let meta = meta.with_rows(&bytes);
    let path = dir.join(SHARD_JSON);
    let text = serde_json::to_string_pretty(&meta).map_err(|e| ReportError::Results {
        message: format!("shard.json cannot be serialised: {e}"),
    })?;
    std::fs::write(&path, text).map_err(io_error(&path))?;
    Ok(meta)
}
