//! The harness of the parsers' fuzz tests (`tests/fuzz_*.rs` in each crate): structure-aware
//! mutations of valid seed files, a runner with a short default run and a timed long run, a
//! per-case time guard with a watchdog for real hangs, and a capped global allocator so a size
//! field that asks for gigabytes fails the run instead of the machine.
//!
//! A fuzz test writes each mutated file to a temporary folder, calls the real parser and checks
//! [`verdict`]: the parser returned `Ok`, or an error whose `Display` names the file.
//!
//! - Short run (the default, in `cargo test`): `short_cases` cases from a fixed seed, or
//!   `PROPTEST_CASES` of them.
//! - Long run: `TWINFAULT_FUZZ_SECONDS=600` runs rounds of [`ROUND_CASES`] cases, each round from
//!   a new seed (`TWINFAULT_FUZZ_SEED` + round), until the time is up, and prints the count.
#![warn(missing_docs)]

use std::fmt::{Debug, Display};
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};

#[global_allocator]
static ALLOCATOR: cap::Cap<std::alloc::System> =
    cap::Cap::new(std::alloc::System, MEMORY_LIMIT_BYTES);

/// The most a fuzz binary may hold at once. An allocation past it aborts the run with
/// "memory allocation of N bytes failed": a size field read from a file was trusted.
pub const MEMORY_LIMIT_BYTES: usize = 2 << 30;

/// Bytes the fuzz binary holds now.
pub fn allocated_bytes() -> usize {
    ALLOCATOR.allocated()
}

/// The longest one case may take before it fails as a hang (a guard, not a benchmark).
pub const CASE_LIMIT: Duration = Duration::from_secs(2);

/// A case still running after this is a real hang: the watchdog prints it and aborts.
pub const WATCHDOG_LIMIT: Duration = Duration::from_secs(60);

/// Cases per round of a long run.
pub const ROUND_CASES: u32 = 500;

/// What the parser did with one case.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// It read the file.
    Accepted,
    /// It refused the file with an error naming it.
    Refused,
}

/// `Ok` → [`Verdict::Accepted`]; an error → [`Verdict::Refused`] if its `Display` contains
/// `names` (the file's path, or the folder the files are in), otherwise a failing case.
pub fn verdict<T, E: Display>(
    result: &Result<T, E>,
    names: &Path,
) -> Result<Verdict, TestCaseError> {
    match result {
        Ok(_) => Ok(Verdict::Accepted),
        Err(e) => {
            let msg = e.to_string();
            let want = names.display().to_string();
            if msg.contains(&want) {
                Ok(Verdict::Refused)
            } else {
                Err(TestCaseError::fail(format!(
                    "the error does not name `{want}`: {msg}"
                )))
            }
        }
    }
}

/// The counts of a fuzz run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Report {
    /// Cases tried (not counting shrinking).
    pub cases: u64,
    /// Of which the parser accepted.
    pub accepted: u64,
    /// Of which the parser refused with an error naming the file.
    pub refused: u64,
    /// Wall time of the run.
    pub elapsed: Duration,
}

/// The case the watchdog is watching: its start and its input, printed if it hangs.
static CURRENT: Mutex<Option<(Instant, String)>> = Mutex::new(None);

fn start_watchdog() {
    static STARTED: std::sync::Once = std::sync::Once::new();
    STARTED.call_once(|| {
        std::thread::spawn(|| {
            loop {
                std::thread::sleep(Duration::from_secs(1));
                let current = CURRENT.lock().unwrap_or_else(|e| e.into_inner());
                if let Some((start, input)) = current.as_ref()
                    && start.elapsed() > WATCHDOG_LIMIT
                {
                    eprintln!(
                        "fuzz watchdog: a case has run for {:?}, a hang; its input:\n{input}",
                        start.elapsed()
                    );
                    std::process::abort();
                }
            }
        });
    });
}

/// Panics seen by the hook, caught or not: a parser that catches a dependency's panic and turns
/// it into an error still fails the case, so such panics are found and fixed at the source.
static PANICS: AtomicU64 = AtomicU64::new(0);

fn count_panics() {
    static HOOKED: std::sync::Once = std::sync::Once::new();
    HOOKED.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            PANICS.fetch_add(1, Ordering::Relaxed);
            previous(info);
        }));
    });
}

fn env_number(name: &str) -> Option<u64> {
    let v = std::env::var(name).ok()?;
    Some(
        v.trim()
            .parse()
            .unwrap_or_else(|_| panic!("{name}={v}: expected a whole number")),
    )
}

fn runner(cases: u32, seed: u64) -> TestRunner {
    let mut bytes = [0u8; 32];
    bytes[..8].copy_from_slice(&seed.to_le_bytes());
    let config = Config {
        cases,
        failure_persistence: None,
        max_shrink_iters: 2000,
        ..Config::default()
    };
    TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &bytes))
}

/// Runs `test` on inputs drawn from `strategy`: `short_cases` of them by default, or for
/// `TWINFAULT_FUZZ_SECONDS` (see the crate docs). Panics, with the shrunk input, on the first
/// case that fails, panics or exceeds [`CASE_LIMIT`].
pub fn run<S>(
    name: &str,
    short_cases: u32,
    strategy: S,
    test: impl Fn(S::Value) -> Result<Verdict, TestCaseError>,
) -> Report
where
    S: Strategy,
    S::Value: Debug,
{
    start_watchdog();
    count_panics();
    let accepted = AtomicU64::new(0);
    let refused = AtomicU64::new(0);
    let one = |value: S::Value| -> Result<(), TestCaseError> {
        let input = format!("{value:?}");
        *CURRENT.lock().unwrap_or_else(|e| e.into_inner()) = Some((Instant::now(), input));
        let start = Instant::now();
        let panics = PANICS.load(Ordering::Relaxed);
        let outcome = test(value);
        let took = start.elapsed();
        if outcome.is_ok() && PANICS.load(Ordering::Relaxed) != panics {
            return Err(TestCaseError::fail(
                "a panic inside the parser was caught and turned into an error",
            ));
        }
        *CURRENT.lock().unwrap_or_else(|e| e.into_inner()) = None;
        match outcome? {
            Verdict::Accepted => accepted.fetch_add(1, Ordering::Relaxed),
            Verdict::Refused => refused.fetch_add(1, Ordering::Relaxed),
        };
        if took > CASE_LIMIT {
            return Err(TestCaseError::fail(format!(
                "took {took:?} (limit {CASE_LIMIT:?}): a hang or a blow-up"
            )));
        }
        Ok(())
    };
    let start = Instant::now();
    let mut cases = 0u64;
    let fail = |seed: u64, e| -> ! {
        panic!("fuzz {name} (seed {seed}): {e}");
    };
    match env_number("TWINFAULT_FUZZ_SECONDS") {
        Some(seconds) => {
            let base = env_number("TWINFAULT_FUZZ_SEED").unwrap_or_else(|| {
                std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_secs())
            });
            let budget = Duration::from_secs(seconds);
            let mut round = 0;
            while start.elapsed() < budget {
                let seed = base.wrapping_add(round);
                if let Err(e) = runner(ROUND_CASES, seed).run(&strategy, one) {
                    fail(seed, e);
                }
                cases += u64::from(ROUND_CASES);
                round += 1;
            }
        }
        None => {
            let n = env_number("PROPTEST_CASES").map_or(short_cases, |n| n as u32);
            if let Err(e) = runner(n, 0).run(&strategy, one) {
                fail(0, e);
            }
            cases = u64::from(n);
        }
    }
    let report = Report {
        cases,
        accepted: accepted.load(Ordering::Relaxed),
        refused: refused.load(Ordering::Relaxed),
        elapsed: start.elapsed(),
    };
    eprintln!(
        "fuzz {name}: {} cases in {:.1} s ({} accepted, {} refused with the file named); \
         heap in use after the run: {} MiB",
        report.cases,
        report.elapsed.as_secs_f64(),
        report.accepted,
        report.refused,
        allocated_bytes() >> 20
    );
    report
}

/// Replacements for a number in a file: empty, not finite, huge, negative, out of every
/// integer type, subnormal, not a number at all.
pub const HOSTILE_NUMBERS: &[&str] = &[
    "",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "-1",
    "0",
    "-0",
    "1e308",
    "-1e308",
    "1e999",
    "1000000000000",
    "4294967296",
    "18446744073709551616",
    "-9223372036854775809",
    "1e-320",
    "0x10",
    "1_000",
    "abc",
    "\"\"",
    "99999999999999999999999999999999999999999999999999999999999999999999999999999999",
];

/// A position in whatever a mutation edits (a line, a byte, a number), taken modulo its count
/// so the same case shrinks toward the start of the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct At(pub usize);

impl At {
    /// The position among `n` (> 0) items.
    pub fn of(self, n: usize) -> usize {
        self.0 % n
    }
}

impl Arbitrary for At {
    type Parameters = ();
    type Strategy = proptest::strategy::Map<std::ops::RangeInclusive<usize>, fn(usize) -> At>;

    fn arbitrary_with((): ()) -> Self::Strategy {
        (0..=usize::MAX).prop_map(At)
    }
}

/// What a format looks like to its mutations.
#[derive(Debug, Clone, Copy)]
pub struct Format {
    /// A deeply nested line: its start, then the opening and closing text of one level
    /// (`deep = ` and `[`/`]`, or `<a>`/`</a>` with no start).
    pub nest: (&'static str, &'static str, &'static str),
    /// Fragments worth inserting (a duplicate key, an unknown element, a stray quote).
    pub snippets: &'static [&'static str],
    /// Whether lines are comma-separated cells whose columns can be dropped or swapped.
    pub columns: bool,
}

/// One structure-aware edit of a text file.
#[derive(Debug, Clone)]
pub enum Mutation {
    /// Deletes a line (a field, an element, a row).
    DeleteLine(At),
    /// Duplicates a line in place (a duplicate key, a repeated row).
    DuplicateLine(At),
    /// Swaps two lines (rows out of order, a key under the wrong section).
    SwapLines(At, At),
    /// Cuts the file at a byte.
    Truncate(At),
    /// Flips one bit of one byte (may leave invalid UTF-8).
    FlipBit(At, u8),
    /// Replaces the n-th number with one of [`HOSTILE_NUMBERS`].
    ReplaceNumber(At, &'static str),
    /// Changes the last digit of the n-th number: a file that usually stays valid, so the cases
    /// also reach the code past the checks.
    NudgeNumber(At),
    /// Inserts one of the format's snippets at a line start.
    InsertSnippet(At, &'static str),
    /// Inserts a line nested `depth` levels deep (the format's `nest`).
    Nest(At, u16),
    /// Deletes the n-th comma-separated cell of every line (a dropped column).
    DropColumn(At),
    /// Swaps two cells of every line (columns out of order).
    SwapColumns(At, At),
}

/// Up to `max` mutations for `format`.
pub fn mutations(format: Format, max: usize) -> impl Strategy<Value = Vec<Mutation>> {
    let snippets = format.snippets;
    let snippet = if snippets.is_empty() {
        Just("").boxed()
    } else {
        proptest::sample::select(snippets).boxed()
    };
    let mut options: Vec<(u32, BoxedStrategy<Mutation>)> = vec![
        (3, any::<At>().prop_map(Mutation::DeleteLine).boxed()),
        (2, any::<At>().prop_map(Mutation::DuplicateLine).boxed()),
        (
            2,
            (any::<At>(), any::<At>())
                .prop_map(|(a, b)| Mutation::SwapLines(a, b))
                .boxed(),
        ),
        (1, any::<At>().prop_map(Mutation::Truncate).boxed()),
        (
            2,
            (any::<At>(), 0u8..8)
                .prop_map(|(i, b)| Mutation::FlipBit(i, b))
                .boxed(),
        ),
        (
            6,
            (any::<At>(), proptest::sample::select(HOSTILE_NUMBERS))
                .prop_map(|(i, r)| Mutation::ReplaceNumber(i, r))
                .boxed(),
        ),
        (3, any::<At>().prop_map(Mutation::NudgeNumber).boxed()),
        (
            2,
            (any::<At>(), snippet)
                .prop_map(|(i, s)| Mutation::InsertSnippet(i, s))
                .boxed(),
        ),
        (
            1,
            (any::<At>(), prop_oneof![1u16..8, 100u16..20_000])
                .prop_map(|(i, d)| Mutation::Nest(i, d))
                .boxed(),
        ),
    ];
    if format.columns {
        options.push((2, any::<At>().prop_map(Mutation::DropColumn).boxed()));
        options.push((
            1,
            (any::<At>(), any::<At>())
                .prop_map(|(a, b)| Mutation::SwapColumns(a, b))
                .boxed(),
        ));
    }
    proptest::collection::vec(proptest::strategy::Union::new_weighted(options), 1..=max)
}

/// Byte ranges of the numbers in `text` (an optional `-`, digits, `.`, exponent).
fn numbers(text: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < text.len() {
        let starts = text[i].is_ascii_digit()
            || (text[i] == b'-' && text.get(i + 1).is_some_and(u8::is_ascii_digit));
        let after_word = i > 0 && (text[i - 1].is_ascii_alphanumeric() || text[i - 1] == b'_');
        if starts && !after_word {
            let mut j = i + 1;
            while j < text.len()
                && (text[j].is_ascii_digit()
                    || matches!(text[j], b'.' | b'e' | b'E')
                    || (matches!(text[j], b'-' | b'+') && matches!(text[j - 1], b'e' | b'E')))
            {
                j += 1;
            }
            out.push((i, j));
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

fn lines(bytes: &[u8]) -> Vec<Vec<u8>> {
    bytes.split(|&b| b == b'\n').map(<[u8]>::to_vec).collect()
}

fn join(lines: &[Vec<u8>]) -> Vec<u8> {
    lines.join(&b'\n')
}

fn map_cells(bytes: &[u8], f: impl Fn(&mut Vec<&[u8]>)) -> Vec<u8> {
    let out: Vec<Vec<u8>> = bytes
        .split(|&b| b == b'\n')
        .map(|line| {
            let mut cells: Vec<&[u8]> = line.split(|&b| b == b',').collect();
            f(&mut cells);
            cells.join(&b',')
        })
        .collect();
    join(&out)
}

/// Applies `mutations` to `seed` in order.
pub fn apply(seed: &[u8], format: Format, mutations: &[Mutation]) -> Vec<u8> {
    let mut bytes = seed.to_vec();
    for m in mutations {
        bytes = apply_one(bytes, format, m);
    }
    bytes
}

fn apply_one(mut bytes: Vec<u8>, format: Format, m: &Mutation) -> Vec<u8> {
    let mut ls = lines(&bytes);
    let n = ls.len();
    match m {
        Mutation::DeleteLine(i) => {
            ls.remove(i.of(n));
            join(&ls)
        }
        Mutation::DuplicateLine(i) => {
            let k = i.of(n);
            ls.insert(k, ls[k].clone());
            join(&ls)
        }
        Mutation::SwapLines(a, b) => {
            ls.swap(a.of(n), b.of(n));
            join(&ls)
        }
        Mutation::Truncate(i) => {
            bytes.truncate(i.of(bytes.len() + 1));
            bytes
        }
        Mutation::FlipBit(i, bit) => {
            if !bytes.is_empty() {
                let k = i.of(bytes.len());
                bytes[k] ^= 1 << bit;
            }
            bytes
        }
        Mutation::ReplaceNumber(i, with) => {
            let found = numbers(&bytes);
            if found.is_empty() {
                return bytes;
            }
            let (s, e) = found[i.of(found.len())];
            bytes.splice(s..e, with.bytes());
            bytes
        }
        Mutation::NudgeNumber(i) => {
            let found = numbers(&bytes);
            if let Some(&(_, e)) = found.get(i.of(found.len().max(1))) {
                let last = bytes[e - 1];
                if last.is_ascii_digit() {
                    bytes[e - 1] = b'0' + (last - b'0' + 1) % 10;
                }
            }
            bytes
        }
        Mutation::InsertSnippet(i, snippet) => {
            let k = i.of(n);
            ls.insert(k, snippet.as_bytes().to_vec());
            join(&ls)
        }
        Mutation::Nest(i, depth) => {
            let (start, open, close) = format.nest;
            let d = usize::from(*depth);
            let line = format!("{start}{}{}", open.repeat(d), close.repeat(d));
            ls.insert(i.of(n), line.into_bytes());
            join(&ls)
        }
        Mutation::DropColumn(i) => map_cells(&bytes, |cells| {
            if cells.len() > 1 {
                cells.remove(i.of(cells.len()));
            }
        }),
        Mutation::SwapColumns(a, b) => map_cells(&bytes, |cells| {
            let n = cells.len();
            cells.swap(a.of(n), b.of(n));
        }),
    }
}

/// Byte-level edits of a binary file, for formats with no text structure.
#[derive(Debug, Clone)]
pub enum ByteMutation {
    /// Flips one bit.
    FlipBit(At, u8),
    /// Overwrites 1 to 8 bytes with a little-endian integer (a huge or negative size field).
    Overwrite(At, u64, u8),
    /// Cuts the file at a byte.
    Truncate(At),
    /// Deletes a run of up to 64 bytes.
    Delete(At, u8),
    /// Repeats a run of up to 64 bytes in place.
    Repeat(At, u8),
}

/// Integers that make good size fields: zero, one, the edges of every integer type.
pub fn hostile_integer() -> impl Strategy<Value = u64> {
    prop_oneof![
        Just(0u64),
        Just(1),
        Just(0x7f),
        Just(0xff),
        Just(0x7fff_ffff),
        Just(0xffff_ffff),
        Just(1 << 40),
        Just(i64::MAX as u64),
        Just(u64::MAX),
        any::<u64>(),
    ]
}

/// Up to `max` byte mutations.
pub fn byte_mutations(max: usize) -> impl Strategy<Value = Vec<ByteMutation>> {
    let one = prop_oneof![
        3 => (any::<At>(), 0u8..8).prop_map(|(i, b)| ByteMutation::FlipBit(i, b)),
        3 => (any::<At>(), hostile_integer(), 1u8..=8)
            .prop_map(|(i, v, w)| ByteMutation::Overwrite(i, v, w)),
        1 => any::<At>().prop_map(ByteMutation::Truncate),
        1 => (any::<At>(), 1u8..=64).prop_map(|(i, n)| ByteMutation::Delete(i, n)),
        1 => (any::<At>(), 1u8..=64).prop_map(|(i, n)| ByteMutation::Repeat(i, n)),
    ];
    proptest::collection::vec(one, 1..=max)
}

/// Applies byte mutations to the part of the file worth hitting (a header, a footer): indices
/// are drawn over `focus`, clipped to the file as it shrinks or grows.
pub fn apply_bytes(bytes: &mut Vec<u8>, focus: std::ops::Range<usize>, mutations: &[ByteMutation]) {
    for m in mutations {
        let end = focus.end.min(bytes.len());
        let start = focus.start.min(end);
        let len = end - start;
        if len == 0 {
            return;
        }
        let focus = start;
        match m {
            ByteMutation::FlipBit(i, bit) => bytes[focus + i.of(len)] ^= 1 << bit,
            ByteMutation::Overwrite(i, v, width) => {
                let at = focus + i.of(len);
                let w = usize::from(*width).min(bytes.len() - at);
                bytes[at..at + w].copy_from_slice(&v.to_le_bytes()[..w]);
            }
            ByteMutation::Truncate(i) => bytes.truncate(focus + i.of(len + 1)),
            ByteMutation::Delete(i, n) => {
                let at = focus + i.of(len);
                let end = (at + usize::from(*n)).min(bytes.len());
                bytes.drain(at..end);
            }
            ByteMutation::Repeat(i, n) => {
                let at = focus + i.of(len);
                let end = (at + usize::from(*n)).min(bytes.len());
                let run = bytes[at..end].to_vec();
                bytes.splice(at..at, run);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_are_found_and_words_are_not() {
        let text = b"a1 = 3.5e-2, b = -4; joint2 x=\"0 0 1\"";
        let found: Vec<&[u8]> = numbers(text)
            .into_iter()
            .map(|(s, e)| &text[s..e])
            .collect();
        assert_eq!(
            found,
            [&b"3.5e-2"[..], b"-4", b"0", b"0", b"1"],
            "{found:?}"
        );
    }

    #[test]
    fn column_and_line_mutations_edit_what_they_say() {
        let csv = Format {
            nest: ("", "", ""),
            snippets: &[],
            columns: true,
        };
        let seed = b"a,b,c\n1,2,3";
        let out = apply(seed, csv, &[Mutation::DropColumn(At(0))]);
        assert_eq!(out, b"b,c\n2,3");
        let out = apply(seed, csv, &[Mutation::ReplaceNumber(At(0), "NaN")]);
        assert_eq!(out, b"a,b,c\nNaN,2,3");
        let out = apply(seed, csv, &[Mutation::DeleteLine(At(0))]);
        assert_eq!(out, b"1,2,3");
    }

    #[test]
    fn byte_overwrites_stay_inside_the_focus() {
        let mut bytes = vec![0u8; 16];
        apply_bytes(
            &mut bytes,
            12..16,
            &[ByteMutation::Overwrite(At(0), u64::MAX, 8)],
        );
        assert_eq!(bytes[..12], [0u8; 12]);
        assert_eq!(bytes[12..], [0xff; 4]);
    }

    #[test]
    fn an_error_that_does_not_name_the_file_fails_the_case() {
        let path = Path::new("/tmp/x/robot.urdf");
        let named: Result<(), String> = Err("/tmp/x/robot.urdf: broken".into());
        let unnamed: Result<(), String> = Err("broken".into());
        assert_eq!(verdict(&named, path).unwrap(), Verdict::Refused);
        assert!(verdict(&unnamed, path).is_err());
    }
}
