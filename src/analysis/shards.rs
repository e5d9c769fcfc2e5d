//! A Monte Carlo study split into shards — `K/N`, instances `⌊nK/N⌋ .. ⌊n(K+1)/N⌋` —
//! and the shards' partial results read back and checked before they are merged.
//!
//! A shard's directory holds `instances.csv` (its rows) and `shard.json`
//! ([`ShardMeta`]): which shard of which run it is, the study as TOML, and two content
//! hashes — of the rows' file and of the fields that identify the run — so that an
//! edited, cut or mixed-up shard is refused with its name. The hashes are 64-bit
//! FNV-1a: they catch edits and truncation, not deliberate forgery. On top of them,
//! every row's sampled parameters are drawn again from the seed and compared.

use crate::analysis::montecarlo::{self, Row, RunInfo};
use crate::analysis::Progress;
use crate::model::trajectory::Setpoints;
use crate::study::uncertainty::MonteCarlo;
use crate::study::Study;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The file a shard's metadata is written to.
pub const SHARD_JSON: &str = "shard.json";
/// The file a shard's (and a Monte Carlo report's) rows are written to.
pub const INSTANCES_CSV: &str = "instances.csv";

/// Shards that cannot be merged, or a shard argument that makes no sense; the message
/// names the shard, file or instance and the fix.
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Study(#[from] crate::study::StudyError),
    #[error(transparent)]
    Run(#[from] montecarlo::McError),
}

fn invalid(message: impl Into<String>) -> ShardError {
    ShardError::Invalid(message.into())
}

/// `K/N`: shard K (from 0) of N.
///
/// ```
/// use hexrobust::analysis::shards::{parse_shard, shard_range};
/// assert_eq!(parse_shard("1/4").unwrap(), (1, 4));
/// assert!(parse_shard("4/4").is_err());
/// assert_eq!(shard_range(10, 1, 4), 2..5);
/// ```
pub fn parse_shard(text: &str) -> Result<(u64, u64), ShardError> {
    let bad = |why: &str| {
        invalid(format!(
            "--shard {text}: {why}; give K/N with N at least 1 and K from 0 to N-1, e.g. 0/4"
        ))
    };
    let (k, n) = text.split_once('/').ok_or_else(|| bad("expected K/N"))?;
    let k: u64 = k.trim().parse().map_err(|_| bad("K is not a whole number"))?;
    let n: u64 = n.trim().parse().map_err(|_| bad("N is not a whole number"))?;
    if n == 0 || k >= n {
        return Err(bad("K must be below N"));
    }
    Ok((k, n))
}

/// The instances of shard `k` of `shards` over `n`.
pub fn shard_range(n: u64, k: u64, shards: u64) -> std::ops::Range<u64> {
    (n * k / shards)..(n * (k + 1) / shards)
}

/// FNV-1a, 64 bits, in hex.
pub fn fnv1a64(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// `shard.json`: one shard of one run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ShardMeta {
    pub shard: u64,
    pub shards: u64,
    /// Its instances are `first..end`.
    pub first: u64,
    pub end: u64,
    /// Instances of the whole run.
    pub instances: u64,
    pub seed: u32,
    pub control_steps: usize,
    /// The study, as TOML (the merged study, if it extends another).
    pub study: String,
    /// The study file the shard was run from.
    pub source: PathBuf,
    pub run: RunInfo,
    /// Hash of `instances.csv`.
    pub rows_fnv1a64: String,
    /// Hash of the fields above that identify the run and the shard.
    pub identity_fnv1a64: String,
}

impl ShardMeta {
    /// The metadata of shard `k/of` of a run, with its identity hash (the rows' hash is
    /// set by [`ShardMeta::with_rows`]).
    pub fn new(
        study: &Study,
        mc: &MonteCarlo,
        setpoints: &Setpoints,
        (k, of): (u64, u64),
        run: RunInfo,
    ) -> Result<ShardMeta, ShardError> {
        let range = shard_range(mc.instances, k, of);
        let mut meta = ShardMeta {
            shard: k,
            shards: of,
            first: range.start,
            end: range.end,
            instances: mc.instances,
            seed: mc.seed,
            control_steps: setpoints.len(),
            study: toml::to_string(&study.written)
                .map_err(|e| invalid(format!("the study cannot be written as TOML: {e}")))?,
            source: study.source.clone(),
            run,
            rows_fnv1a64: String::new(),
            identity_fnv1a64: String::new(),
        };
        meta.identity_fnv1a64 = meta.identity_hash();
        Ok(meta)
    }

    /// With the hash of the rows' file as written.
    pub fn with_rows(mut self, csv_bytes: &[u8]) -> ShardMeta {
        self.rows_fnv1a64 = fnv1a64(csv_bytes);
        self
    }

    fn identity_hash(&self) -> String {
        let identity = (
            self.shard,
            self.shards,
            self.first,
            self.end,
            self.instances,
            self.seed,
            self.control_steps,
            &self.study,
        );
        fnv1a64(serde_json::to_string(&identity).unwrap_or_default().as_bytes())
    }

    fn range(&self) -> std::ops::Range<u64> {
        self.first..self.end
    }
}

/// Every shard of one run, checked, with the merged rows in instance order.
pub struct ShardSet {
    pub study: Study,
    pub mc: MonteCarlo,
    pub setpoints: Setpoints,
    pub rows: Vec<Row>,
    /// The shards' run records combined: seconds summed, engines listed.
    pub run: RunInfo,
    pub dirs: Vec<PathBuf>,
}

fn read_meta(dir: &Path) -> Result<ShardMeta, ShardError> {
    let p = dir.join(SHARD_JSON);
    let text = crate::study::input::read_input_text(
        &p,
        crate::study::input::MAX_JSON_BYTES,
        "the shard.json that `run --shard K/N` wrote",
    )
    .map_err(|e| match e {
        crate::study::input::InputError::Io { cause, .. } => invalid(format!(
            "{}: not a shard ({}: {cause}); give the directories that `run --shard K/N` wrote",
            dir.display(),
            p.display()
        )),
        e => invalid(e.to_string()),
    })?;
    let meta: ShardMeta = serde_json::from_str(&text).map_err(|e| {
        invalid(format!(
            "{}: not a shard's metadata ({e}); the shard is damaged or from another version: run it again",
            p.display()
        ))
    })?;
    if meta.identity_fnv1a64 != meta.identity_hash() {
        return Err(invalid(format!(
            "{}: edited after the shard was written (its content hash does not match its study, seed or range); run shard {}/{} again",
            p.display(),
            meta.shard,
            meta.shards
        )));
    }
    if meta.shards == 0
        || meta.shard >= meta.shards
        || shard_range(meta.instances, meta.shard, meta.shards) != meta.range()
    {
        return Err(invalid(format!(
            "{}: shard {}/{} cannot hold instances {}..{} of {}; run it again",
            p.display(),
            meta.shard,
            meta.shards,
            meta.first,
            meta.end,
            meta.instances
        )));
    }
    Ok(meta)
}

/// Whether `out` is one of `dirs` (the same directory, however spelled).
pub fn is_one_of(out: &Path, dirs: &[PathBuf]) -> Option<PathBuf> {
    let o = out.canonicalize().ok()?;
    dirs.iter()
        .find(|d| d.canonicalize().is_ok_and(|d| d == o))
        .cloned()
}

/// Reads the shards in `dirs` (any order) and checks that they are every shard of one
/// run, once, unedited: the run's identity, each shard's range, the rows' content
/// hash, each row's instance number and its sampled parameters against the seed.
pub fn read_shards(dirs: &[PathBuf]) -> Result<ShardSet, ShardError> {
    read_shards_with(dirs, |_| {})
}

/// [`read_shards`], calling `progress` after each shard is checked with the instances
/// checked so far (`"instances checked"`, of the run's instance count).
pub fn read_shards_with(
    dirs: &[PathBuf],
    mut progress: impl FnMut(Progress),
) -> Result<ShardSet, ShardError> {
    if dirs.is_empty() {
        return Err(invalid("merge: give the shard directories"));
    }
    let metas: Vec<ShardMeta> = dirs.iter().map(|d| read_meta(d)).collect::<Result<_, _>>()?;
    let first = &metas[0];
    for (d, m) in dirs.iter().zip(&metas).skip(1) {
        let differs = [
            ("study", m.study != first.study),
            ("instances", m.instances != first.instances),
            ("seed", m.seed != first.seed),
            ("control_steps", m.control_steps != first.control_steps),
            ("shards", m.shards != first.shards),
        ];
        if let Some((key, _)) = differs.iter().find(|(_, d)| *d) {
            return Err(invalid(format!(
                "{}: its `{key}` differs from {}'s: shards of different runs cannot be merged",
                d.display(),
                dirs[0].display()
            )));
        }
    }
    let (of, n) = (first.shards, first.instances);
    for (i, m) in metas.iter().enumerate() {
        if let Some(j) = metas[..i].iter().position(|o| o.shard == m.shard) {
            return Err(invalid(format!(
                "merge: shard {}/{of} is given twice ({} and {}); give each shard once",
                m.shard,
                dirs[j].display(),
                dirs[i].display()
            )));
        }
    }
    let missing: Vec<String> = (0..of)
        .filter(|k| !metas.iter().any(|m| m.shard == *k))
        .map(|k| {
            let r = shard_range(n, k, of);
            format!("{k}/{of} (instances {}..{})", r.start, r.end)
        })
        .collect();
    if !missing.is_empty() {
        return Err(invalid(format!(
            "merge: shard{} {} missing; run {} with `hexrobust run STUDY --shard K/{of}` and merge again",
            if missing.len() > 1 { "s" } else { "" },
            missing.join(", "),
            if missing.len() > 1 { "them" } else { "it" }
        )));
    }
    let shard_json = dirs[0].join(SHARD_JSON);
    let mut study = Study::parse(&first.study, &shard_json)
        .map_err(|e| invalid(format!("the study carried in {}: {e}", shard_json.display())))?;
    // the report names the study file the shards were run from, as an unsharded run does
    study.source = first.source.clone();
    let mut mc = study
        .montecarlo
        .clone()
        .ok_or_else(|| invalid(format!("{}: the study has no [montecarlo]", shard_json.display())))?;
    mc.instances = n;
    mc.seed = first.seed;
    // every row of the run is held, and one shard's file at a time beside them
    let largest = dirs
        .iter()
        .map(|d| std::fs::metadata(d.join(INSTANCES_CSV)).map_or(0, |m| m.len()))
        .max()
        .unwrap_or(0);
    crate::study::budget::check(
        montecarlo::memory_need(&study, &mc, n, format!("merge: {n} instances")).plus_fixed(largest),
    )
    .map_err(|e| invalid(e.to_string()))?;
    let sampler = mc.sampler(mc.instances).map_err(montecarlo::McError::from)?;
    let nominal = study.nominal_instance();
    let mut order: Vec<usize> = (0..metas.len()).collect();
    order.sort_by_key(|&i| metas[i].shard);
    let mut rows = Vec::new();
    let mut seconds = 0.0;
    let mut engines: Vec<String> = Vec::new();
    for i in order {
        let (dir, m) = (&dirs[i], &metas[i]);
        let csv = dir.join(INSTANCES_CSV);
        let cap = montecarlo::csv_cap(&study, &mc, m.end - m.first);
        let bytes =
            crate::study::input::read_input(&csv, cap, "the instances.csv that `run --shard K/N` wrote")
                .map_err(|e| invalid(e.to_string()))?;
        if m.rows_fnv1a64 != fnv1a64(&bytes) {
            return Err(invalid(format!(
                "{}: edited or cut after shard {}/{of} was written (its content hash differs from the one in {SHARD_JSON}); run the shard again",
                csv.display(),
                m.shard
            )));
        }
        if m.run.stopped_early_at.is_some() {
            return Err(invalid(format!(
                "{}: shard {}/{of} stopped early at its target half-width and does not hold all its instances; shards to be merged must run without `target`",
                dir.display(),
                m.shard
            )));
        }
        let shard_rows = montecarlo::read_csv_bytes(&bytes, &csv, &study, &mc)?;
        for (j, r) in shard_rows.iter().enumerate() {
            let expected = m.first + j as u64;
            if r.index != expected {
                return Err(invalid(format!(
                    "{}: instance {expected} is missing (row {} holds instance {}); run shard {}/{of} again",
                    csv.display(),
                    2 + study.controllers.len() * j,
                    r.index,
                    m.shard
                )));
            }
            let (_, values) = mc.instance(&sampler, &nominal, r.index);
            if values != r.values {
                return Err(invalid(format!(
                    "{}: instance {}'s sampled parameters are not those seed {} draws: the seed or the rows were edited; run shard {}/{of} again",
                    csv.display(),
                    r.index,
                    mc.seed,
                    m.shard
                )));
            }
        }
        if shard_rows.len() as u64 != m.end - m.first {
            return Err(invalid(format!(
                "{}: holds {} of its {} instances (instance {} is the first missing); run shard {}/{of} again",
                csv.display(),
                shard_rows.len(),
                m.end - m.first,
                m.first + shard_rows.len() as u64,
                m.shard
            )));
        }
        rows.extend(shard_rows);
        progress(Progress::new("instances checked", rows.len() as u64, n));
        seconds += m.run.seconds;
        if !engines.contains(&m.run.engine) {
            engines.push(m.run.engine.clone());
        }
    }
    let setpoints = study.setpoints()?.truncated(first.control_steps);
    let run = RunInfo {
        engine: engines.join(", "),
        seconds,
        stopped_early_at: None,
        control_steps: setpoints.len(),
        duration_s: (setpoints.len() - 1) as f64 * study.dt_s,
        merged_from: Some(dirs.iter().map(|d| d.display().to_string()).collect()),
    };
    Ok(ShardSet {
        study,
        mc,
        setpoints,
        rows,
        run,
        dirs: dirs.to_vec(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a64_matches_the_reference_values() {
        // the published test vectors of the 64-bit FNV-1a hash
        assert_eq!(fnv1a64(b""), "cbf29ce484222325");
        assert_eq!(fnv1a64(b"a"), "af63dc4c8601ec8c");
        assert_eq!(fnv1a64(b"foobar"), "85944171f73967e8");
    }

    #[test]
    fn shard_ranges_cover_every_instance_once() {
        for n in [0u64, 1, 7, 37, 1000] {
            for of in 1..9u64 {
                let mut next = 0;
                for k in 0..of {
                    let r = shard_range(n, k, of);
                    assert_eq!(r.start, next);
                    next = r.end;
                }
                assert_eq!(next, n);
            }
        }
        for bad in ["", "3", "a/2", "1/0", "2/2", "-1/4", "1/-4"] {
            assert!(parse_shard(bad).is_err(), "{bad}");
        }
    }
}
