//! What every `summary.json` (and `sweep.json`) says about itself: the version of its
//! layout, the tool that wrote it, the study it ran and when.
//!
//! - `schema_version` — [`SCHEMA_VERSION`], semantic versioning of the file layout:
//!   the **major** number changes when a field is removed, renamed or changes type or
//!   meaning (a reader written for 1.x may break); the **minor** number when a field
//!   is added (a reader of 1.x keeps working, it ignores what it does not know); the
//!   **patch** number for a fix of the schema or the dictionary that changes no file.
//!   `docs/schema/*.schema.json` are generated from the Rust types and a test fails
//!   when they differ from the committed ones, so the layout cannot change unnoticed.
//! - `tool_version` — the crate's version (`CARGO_PKG_VERSION`).
//! - `study_sha256` — SHA-256 of the resolved study as TOML ([`Study::to_toml`]: the
//!   study file after its `extends` chain is merged and any `--set` applied, the
//!   self-contained study a shard stores), in lower-case hex. It is the same for a run
//!   and for the merge of its shards, and changes when any file of the chain or any
//!   override changes a value; comments and layout of the files do not change it.
//!   A study whose path is a CSV of poses names that file, so the hash also covers
//!   the file's text as the study read it (its SHA-256 appended to the TOML as a
//!   comment line): the same study over edited poses hashes differently.
//! - `created_utc` — when the file was written, RFC 3339 in UTC to the second
//!   (`2026-12-18T09:30:00Z`); with `SOURCE_DATE_EPOCH` set (seconds since 1970, as
//!   in reproducible builds) that time instead, so that tests and baselines stay
//!   byte for byte the same.

use super::ReportError;
use crate::study::{Study, StudyPath};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The layout version of every `summary.json` and `sweep.json` (see the module docs
/// for when each part changes).
pub const SCHEMA_VERSION: &str = "1.1.0";

/// The environment variable that fixes `created_utc`.
pub const SOURCE_DATE_EPOCH: &str = "SOURCE_DATE_EPOCH";

/// The fields every `summary.json` and `sweep.json` opens with.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Provenance {
    /// The file layout's semantic version ([`SCHEMA_VERSION`]).
    #[schemars(pattern(r"^[0-9]+\.[0-9]+\.[0-9]+$"))]
    pub schema_version: String,
    /// The version of hexrobust that wrote the file.
    pub tool_version: String,
    /// SHA-256 (lower-case hex) of the resolved study as TOML: after `extends` and
    /// `--set`.
    #[schemars(pattern(r"^[0-9a-f]{64}$"))]
    pub study_sha256: String,
    /// When the file was written (RFC 3339, UTC, to the second), or the time
    /// `SOURCE_DATE_EPOCH` gives.
    #[schemars(pattern(r"^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}Z$"))]
    pub created_utc: String,
}

/// A file's body with its [`Provenance`] fields beside its own (one JSON object).
#[derive(Clone, Debug, Serialize, JsonSchema)]
pub struct Stamped<T> {
    #[serde(flatten)]
    pub provenance: Provenance,
    #[serde(flatten)]
    pub body: T,
}

impl Provenance {
    /// The provenance of a file about `study`, written now (or at
    /// `SOURCE_DATE_EPOCH`).
    pub fn of(study: &Study) -> Result<Provenance, ReportError> {
        Ok(Provenance {
            schema_version: SCHEMA_VERSION.to_string(),
            tool_version: env!("CARGO_PKG_VERSION").to_string(),
            study_sha256: study_sha256(study),
            created_utc: created_utc().map_err(|message| ReportError::Results { message })?,
        })
    }
}

/// SHA-256 of the resolved study's TOML, lower-case hex; with a CSV path, of the TOML
/// followed by the line `# trajectory.csv sha256 <hex of the file's text>`.
pub fn study_sha256(study: &Study) -> String {
    let mut text = study.to_toml();
    if let StudyPath::Csv { sha256, .. } = &study.path {
        text.push_str(&format!("# trajectory.csv sha256 {sha256}\n"));
    }
    sha256_hex(text.as_bytes())
}

/// SHA-256 of `bytes`, lower-case hex.
pub use crate::study::sha256_hex;

/// The time a file is stamped with: `SOURCE_DATE_EPOCH` when set, else now; an
/// unusable `SOURCE_DATE_EPOCH` is an error that says what to give.
pub fn created_utc() -> Result<String, String> {
    let secs = match std::env::var(SOURCE_DATE_EPOCH) {
        Ok(v) => v.trim().parse::<i64>().ok().filter(|s| *s >= 0).ok_or_else(|| {
            format!(
                "{SOURCE_DATE_EPOCH}={v:?} is not a time: give whole seconds since 1970-01-01T00:00:00Z (e.g. 1766050200), or unset it"
            )
        })?,
        Err(_) => std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs() as i64),
    };
    Ok(rfc3339_utc(secs))
}

/// Seconds since 1970 as RFC 3339 in UTC (`YYYY-MM-DDTHH:MM:SSZ`), by the proleptic
/// Gregorian calendar (days to civil date as in H. Hinnant's `civil_from_days`).
pub fn rfc3339_utc(secs: i64) -> String {
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// `body` serialised with the provenance of `study`, pretty-printed, ending in a
/// newline. The body may not have fields of the provenance's names.
pub fn stamped_json<T: Serialize>(body: &T, study: &Study) -> Result<String, ReportError> {
    stamped_json_with(body, Provenance::of(study)?)
}

/// [`stamped_json`] with a given provenance.
pub fn stamped_json_with<T: Serialize>(body: &T, provenance: Provenance) -> Result<String, ReportError> {
    let err = |e: serde_json::Error| ReportError::Results {
        message: format!("summary.json cannot be serialised: {e}"),
    };
    let mut v = serde_json::to_value(body).map_err(err)?;
    let serde_json::Value::Object(map) = &mut v else {
        return Err(ReportError::Results {
            message: "summary.json: the body is not a JSON object".into(),
        });
    };
    let serde_json::Value::Object(p) = serde_json::to_value(&provenance).map_err(err)? else {
        unreachable!("a struct serialises to an object")
    };
    for (k, value) in p {
        if map.insert(k.clone(), value).is_some() {
            return Err(ReportError::Results {
                message: format!("summary.json: the body has a `{k}` field of its own"),
            });
        }
    }
    let mut text = serde_json::to_string_pretty(&v).map_err(err)?;
    text.push('\n');
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sha256_of_known_vectors() {
        // FIPS 180-2 test vectors
        assert_eq!(
            sha256_hex(b""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    /// A study over a CSV of poses hashes the file's text with the TOML: the same study
    /// over the same text hashes the same (wherever the copy lies), over edited poses
    /// differently, though the TOML names the same file in both.
    #[test]
    fn a_csv_path_study_hashes_the_poses_it_read() {
        let dir = std::env::temp_dir().join(format!("hexrobust-provenance-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let toml = std::fs::read_to_string("studies/own_path.toml").unwrap();
        let csv = std::fs::read_to_string("studies/own_path.csv").unwrap();
        std::fs::write(dir.join("own_path.toml"), &toml).unwrap();
        let hash_with = |poses: &str| {
            std::fs::write(dir.join("own_path.csv"), poses).unwrap();
            let study = Study::load(&dir.join("own_path.toml")).unwrap();
            assert!(matches!(study.path, StudyPath::Csv { .. }));
            (study.to_toml(), study_sha256(&study))
        };
        let (toml_a, a) = hash_with(&csv);
        let (_, again) = hash_with(&csv);
        let edited = csv.replacen("7,0,50,495,6,0,4", "7,0,50,494,6,0,4", 1);
        assert_ne!(edited, csv, "the edit must change a pose");
        let (toml_b, b) = hash_with(&edited);
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(toml_a, toml_b, "the TOML alone does not see the edit");
        assert_eq!(a, again);
        assert_ne!(a, b);
        assert_ne!(a, sha256_hex(toml_a.as_bytes()));
    }

    #[test]
    fn rfc3339_of_known_times() {
        assert_eq!(rfc3339_utc(0), "1970-01-01T00:00:00Z");
        // `date -u -d @951782400`: the leap day of a year divisible by 400
        assert_eq!(rfc3339_utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(rfc3339_utc(1_766_050_200), "2025-12-18T09:30:00Z");
        assert_eq!(rfc3339_utc(4_102_444_799), "2099-12-31T23:59:59Z");
        // every day of four years: the date advances by one, months and years roll over
        let mut last = rfc3339_utc(0);
        for d in 1..(4 * 366) {
            let next = rfc3339_utc(d * 86_400);
            assert!(next > last, "{last} then {next}");
            last = next;
        }
    }
}
