//! The memory budget every command checks its counts against before it allocates.
//!
//! A command that holds something per instance, member, sample or resample (the rows
//! of a Monte Carlo run, a search's population, a design's points) estimates what it
//! will hold from its counts, as an upper bound written next to the code that holds it
//! (each constant says how it was measured), and asks [`Budget::check`] before the
//! first allocation and before its report directory is taken. A count that does not
//! fit is refused with the flag, the estimate, the limit and the largest count that
//! fits, instead of the allocator aborting the process half-way.
//!
//! The limit is the memory the machine has available ([`available`]: on Linux the
//! least of `MemAvailable`, the cgroup's room and the address space `RLIMIT_AS` leaves),
//! or the `--memory SIZE` the user gives ([`set_limit`], [`parse_size`]).

use std::sync::atomic::{AtomicU64, Ordering};

/// The limit when the machine does not say how much memory it has (outside Linux):
/// 4 GiB.
pub const FALLBACK_BYTES: u64 = 4 << 30;

/// What any command holds besides its counts: the program, its threads' stacks and
/// heaps, the engine's batch buffers and the report's figures, 256 MiB (a
/// 10-instance run of the paper's study peaks at about 60 MiB resident).
pub const BASE_BYTES: u64 = 256 << 20;

/// What the engine holds per instance of the batch it is running: the instance's
/// parameters, the kernel's state and accumulators and its metrics. Measured with the
/// peak resident set: `worst studies/robustness.toml --generations 1` with 16 threads
/// (batches of 8,192) grows 3.2 kB per member from 1,000 to 8,000 members, where with
/// 2 threads (batches of 1,024) it grows 1.0 kB: 2.2 kB per instance in flight. 4 kB
/// is the bound.
pub const ENGINE_BYTES_PER_INSTANCE: u64 = 4096;

/// The largest batch a backend runs: the GPU's [`crate::engine::GPU_BATCH`] or the
/// CPU's, whichever is larger on this machine.
pub fn largest_batch() -> u64 {
    let cpu = (crate::engine::CPU_LANES / 6) * 64 * rayon::current_num_threads();
    (crate::engine::GPU_BATCH.max(cpu)) as u64
}

/// The limit `--memory` set (0: none given).
static GIVEN: AtomicU64 = AtomicU64::new(0);

/// Sets the limit every later [`Budget::current`] gives (`--memory SIZE`); `None`
/// goes back to the machine's available memory.
pub fn set_limit(bytes: Option<u64>) {
    GIVEN.store(bytes.unwrap_or(0), Ordering::Relaxed);
}

/// The budget counts are checked against.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Budget {
    /// Bytes the command may hold.
    pub limit: u64,
    /// Whether the limit is the user's `--memory` (else the machine's available memory).
    pub given: bool,
}

/// One count's share of memory: `count` items of `per_item` bytes each, on top of
/// `fixed` bytes (the path's set-points, say) and [`BASE_BYTES`].
#[derive(Clone, Debug, PartialEq)]
pub struct Need {
    /// The flag or field and its value as the user gave it, e.g. `--population 100000000`.
    pub what: String,
    pub count: u64,
    /// What one item is, e.g. `member`, `instance`.
    pub unit: String,
    pub per_item: u64,
    pub fixed: u64,
    /// Items per unit of the flag (a design's base row is `k + 2` parameter points),
    /// and whether the flag takes powers of two only: how the largest count that fits
    /// is given back in the flag's own terms.
    pub flag_unit: u64,
    pub power_of_two: bool,
    /// Bytes the engine holds per item of the batch in flight, and the largest batch
    /// ([`Need::in_batches`]): `min(count, batch_cap) × batch_per_item` on top.
    pub batch_per_item: u64,
    pub batch_cap: u64,
}

impl Need {
    pub fn new(what: impl Into<String>, count: u64, unit: &str, per_item: u64) -> Need {
        Need {
            what: what.into(),
            count,
            unit: unit.into(),
            per_item: per_item.max(1),
            fixed: 0,
            flag_unit: 1,
            power_of_two: false,
            batch_per_item: 0,
            batch_cap: 0,
        }
    }

    /// The same need with its flag counting `items` items a unit, in powers of two
    /// when `power_of_two`.
    pub fn per_flag_unit(mut self, items: u64, power_of_two: bool) -> Need {
        self.flag_unit = items.max(1);
        self.power_of_two = power_of_two;
        self
    }

    /// The same need with `bytes` more that do not depend on the count.
    pub fn plus_fixed(mut self, bytes: u64) -> Need {
        self.fixed = self.fixed.saturating_add(bytes);
        self
    }

    /// The same need with the engine's batch on top: the items run in batches, and
    /// each instance of the batch in flight holds [`ENGINE_BYTES_PER_INSTANCE`] on
    /// top of what it keeps.
    pub fn in_batches(mut self) -> Need {
        self.batch_per_item = ENGINE_BYTES_PER_INSTANCE;
        self.batch_cap = largest_batch();
        self
    }

    /// What the batch in flight holds for `count` items.
    fn batch_bytes(&self, count: u64) -> u64 {
        count.min(self.batch_cap).saturating_mul(self.batch_per_item)
    }

    /// The estimate: base, fixed and every item.
    pub fn bytes(&self) -> u64 {
        BASE_BYTES
            .saturating_add(self.fixed)
            .saturating_add(self.batch_bytes(self.count))
            .saturating_add(self.count.saturating_mul(self.per_item))
    }
}

/// A count refused by the budget: the message names the flag, the estimate, the limit
/// and the largest count that fits.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{}: needs about {} ({} per {}), more than {}; {}", need.what, human(need.bytes()), human(need.per_item), need.unit, limit_words(*budget), fix(need, *budget))]
pub struct BudgetError {
    pub need: Need,
    pub budget: Budget,
}

impl BudgetError {
    /// The largest count that fits the budget (0 when even the fixed part does not).
    pub fn max_count(&self) -> u64 {
        max_count(&self.need, self.budget)
    }
}

/// The largest value of the flag that fits, in the flag's own units.
fn max_count(need: &Need, budget: Budget) -> u64 {
    let room = budget.limit.saturating_sub(BASE_BYTES.saturating_add(need.fixed));
    // beyond a full batch each item costs its own bytes only; below, its batch share too
    let full = need.batch_bytes(need.batch_cap);
    let items = if room >= full.saturating_add(need.batch_cap.saturating_mul(need.per_item)) {
        (room - full) / need.per_item
    } else {
        room / (need.per_item + need.batch_per_item)
    };
    let units = items / need.flag_unit;
    if need.power_of_two && units > 0 {
        1 << (63 - units.leading_zeros())
    } else {
        units
    }
}

fn limit_words(b: Budget) -> String {
    if b.given {
        format!("the {} that --memory gives", human(b.limit))
    } else {
        format!("the {} of memory available", human(b.limit))
    }
}

fn fix(need: &Need, b: Budget) -> String {
    let most = max_count(need, b);
    let raise = if b.given {
        "raise --memory"
    } else {
        "pass --memory SIZE to allow more (at the risk of swapping)"
    };
    if most == 0 {
        let least = human(
            BASE_BYTES
                .saturating_add(need.fixed)
                .saturating_add(need.per_item * need.flag_unit)
                .saturating_add(need.batch_bytes(need.flag_unit)),
        );
        if b.given {
            format!("raise --memory to at least {least}")
        } else {
            format!("free memory (it needs at least {least}) or {raise}")
        }
    } else {
        format!("give at most {} or {raise}", thousands(most))
    }
}

/// `n` with thousands separators: `7,500,000`.
pub fn thousands(n: u64) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// A byte count in words, decimal: `14.9 GB`, `56 B`.
pub fn human(bytes: u64) -> String {
    let b = bytes as f64;
    if b >= 1e12 {
        format!("{:.1} TB", b / 1e12)
    } else if b >= 1e9 {
        format!("{:.1} GB", b / 1e9)
    } else if b >= 1e6 {
        format!("{:.1} MB", b / 1e6)
    } else if b >= 1e3 {
        format!("{:.1} kB", b / 1e3)
    } else {
        format!("{bytes} B")
    }
}

impl Budget {
    /// The `--memory` limit if one was set ([`set_limit`]), else the memory the machine
    /// has available now ([`available`]; [`FALLBACK_BYTES`] where it does not say).
    pub fn current() -> Budget {
        match GIVEN.load(Ordering::Relaxed) {
            0 => Budget {
                limit: available().unwrap_or(FALLBACK_BYTES),
                given: false,
            },
            n => Budget {
                limit: n,
                given: true,
            },
        }
    }

    /// Refuses `need` when its estimate is over the limit.
    pub fn check(&self, need: Need) -> Result<(), BudgetError> {
        if need.bytes() <= self.limit {
            Ok(())
        } else {
            Err(BudgetError { need, budget: *self })
        }
    }
}

/// [`Budget::current`]`.check(need)`.
pub fn check(need: Need) -> Result<(), BudgetError> {
    Budget::current().check(need)
}

/// The memory this process can still take, where the OS says: on Linux the least of
/// `MemAvailable` (`/proc/meminfo`), the cgroup's `memory.max` less its
/// `memory.current`, and three quarters of what `RLIMIT_AS` leaves above the address
/// space in use (the rest for the allocator's and the threads' reservations).
pub fn available() -> Option<u64> {
    #[cfg(target_os = "linux")]
    {
        let kib = |text: &str, key: &str| -> Option<u64> {
            let line = text.lines().find(|l| l.starts_with(key))?;
            line.split_whitespace()
                .nth(1)?
                .parse::<u64>()
                .ok()
                .map(|k| k * 1024)
        };
        let mut least: Option<u64> = std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|t| kib(&t, "MemAvailable:"));
        let mut take = |v: u64| least = Some(least.map_or(v, |l| l.min(v)));
        let read_u64 = |p: &str| std::fs::read_to_string(p).ok()?.trim().parse::<u64>().ok();
        if let (Some(max), Some(cur)) = (
            read_u64("/sys/fs/cgroup/memory.max"),
            read_u64("/sys/fs/cgroup/memory.current"),
        ) {
            take(max.saturating_sub(cur));
        }
        let mut rl = libc::rlimit {
            rlim_cur: 0,
            rlim_max: 0,
        };
        // SAFETY: getrlimit writes the struct it is given and nothing else.
        if unsafe { libc::getrlimit(libc::RLIMIT_AS, &mut rl) } == 0 && rl.rlim_cur != libc::RLIM_INFINITY {
            let used = std::fs::read_to_string("/proc/self/status")
                .ok()
                .and_then(|t| kib(&t, "VmSize:"))
                .unwrap_or(0);
            // rlim_t is 32 bits on some targets
            #[allow(clippy::unnecessary_cast)]
            let limit = rl.rlim_cur as u64;
            take(limit.saturating_sub(used) / 4 * 3);
        }
        least
    }
    #[cfg(not(target_os = "linux"))]
    {
        None
    }
}

/// Reads a size such as `2GiB`, `512MiB`, `1.5GB`, `800M` or `1000000` (bytes):
/// binary units (`KiB`, `MiB`, `GiB`, `TiB`), decimal ones (`kB`, `MB`, `GB`, `TB`),
/// and `K`, `M`, `G`, `T` as binary; case does not matter.
pub fn parse_size(text: &str) -> Result<u64, String> {
    let fix = "give a size such as 2GiB, 512MiB or 1.5GB";
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (num, unit) = t.split_at(split);
    let value: f64 = num
        .parse()
        .map_err(|_| format!("`{text}` is not a size; {fix}"))?;
    let scale: f64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1.0,
        "k" | "kib" => 1024.0,
        "m" | "mib" => 1024.0 * 1024.0,
        "g" | "gib" => 1024.0 * 1024.0 * 1024.0,
        "t" | "tib" => 1024.0f64.powi(4),
        "kb" => 1e3,
        "mb" => 1e6,
        "gb" => 1e9,
        "tb" => 1e12,
        other => return Err(format!("unknown unit `{other}`; {fix}")),
    };
    let bytes = value * scale;
    if !(bytes.is_finite() && (1.0..1.8e19).contains(&bytes)) {
        return Err(format!("`{text}` is out of range; {fix}"));
    }
    Ok(bytes as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_read_in_binary_and_decimal_units() {
        assert_eq!(parse_size("2GiB"), Ok(2 << 30));
        assert_eq!(parse_size("512mib"), Ok(512 << 20));
        assert_eq!(parse_size("1.5GB"), Ok(1_500_000_000));
        assert_eq!(parse_size("800M"), Ok(800 << 20));
        assert_eq!(parse_size("1000"), Ok(1000));
        assert!(parse_size("lots").is_err());
        assert!(parse_size("2 parsecs").is_err());
        assert!(parse_size("0").is_err());
    }

    #[test]
    fn a_refusal_names_the_flag_the_estimate_the_limit_and_the_largest_count() {
        let b = Budget {
            limit: BASE_BYTES + 1_125_000_000,
            given: false,
        };
        let e = b
            .check(Need::new("--population 100000000", 100_000_000, "member", 150))
            .unwrap_err();
        assert_eq!(e.max_count(), 7_500_000);
        let m = e.to_string();
        assert!(m.starts_with("--population 100000000: needs about 15.3 GB (150 B per member), more than the 1.4 GB of memory available; give at most 7,500,000"), "{m}");
        assert!(b
            .check(Need::new("--population 7500000", 7_500_000, "member", 150))
            .is_ok());
        let given = Budget {
            limit: 1 << 20,
            given: true,
        };
        let m = given
            .check(Need::new("--x 1", 1, "thing", 1))
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("that --memory gives; raise --memory to at least 268.4 MB"),
            "{m}"
        );
    }

    /// The count the refusal offers fits, and one more does not, below a full batch
    /// and beyond it.
    #[test]
    fn the_largest_count_offered_is_the_largest_that_fits() {
        for limit in [300u64 << 20, 600 << 20, 8 << 30] {
            let b = Budget { limit, given: true };
            let need = |n: u64| Need::new(format!("--n {n}"), n, "item", 3360).in_batches();
            let most = b.check(need(u64::MAX / 1_000_000)).unwrap_err().max_count();
            assert!(most > 0, "{limit}");
            assert!(b.check(need(most)).is_ok(), "{limit}: {most}");
            assert!(b.check(need(most + 1)).is_err(), "{limit}: {most} + 1");
        }
    }

    #[test]
    fn the_machine_says_how_much_it_has() {
        if cfg!(target_os = "linux") {
            assert!(available().is_some_and(|b| b > 0));
        }
        assert_eq!(thousands(1234567), "1,234,567");
        assert_eq!(thousands(12), "12");
    }
}
