//! Every file parser on hostile bytes (the list in `oneocc_integration::parsers`, shared with
//! the cargo-fuzz targets): arbitrary bytes and random edits of real files (overwrites,
//! truncations, insertions, and ASCII digits swapped in, which turn sizes and counts absurd)
//! never panic, and the whole run stays within a bounded peak memory. One test, run alone in
//! its binary, so the process's high-water mark is this test's.

use oneocc_integration::parsers::{PARSERS, Parser, seed_corpus};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

/// One edit of a seed file.
#[derive(Clone, Debug)]
enum Edit {
    Overwrite(prop::sample::Index, u8),
    Digit(prop::sample::Index, u8),
    Insert(prop::sample::Index, Vec<u8>),
    Truncate(prop::sample::Index),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<prop::sample::Index>(), any::<u8>()).prop_map(|(i, b)| Edit::Overwrite(i, b)),
        (any::<prop::sample::Index>(), b'0'..=b'9').prop_map(|(i, d)| Edit::Digit(i, d)),
        (
            any::<prop::sample::Index>(),
            prop::collection::vec(any::<u8>(), 1..12)
        )
            .prop_map(|(i, v)| Edit::Insert(i, v)),
        any::<prop::sample::Index>().prop_map(Edit::Truncate),
    ]
}

fn apply(mut bytes: Vec<u8>, edits: &[Edit]) -> Vec<u8> {
    for e in edits {
        if bytes.is_empty() {
            break;
        }
        match e {
            Edit::Overwrite(i, b) => {
                let i = i.index(bytes.len());
                bytes[i] = *b;
            }
            Edit::Digit(i, d) => {
                // Lengthen a number: a digit inserted beside a digit (e.g. a shape or a count).
                let i = i.index(bytes.len());
                if let Some(j) = (i..bytes.len()).find(|&j| bytes[j].is_ascii_digit()) {
                    bytes.insert(j, *d);
                }
            }
            Edit::Insert(i, v) => {
                let i = i.index(bytes.len() + 1);
                bytes.splice(i..i, v.iter().copied());
            }
            Edit::Truncate(i) => bytes.truncate(i.index(bytes.len())),
        }
    }
    bytes
}

/// Runs `parser` on `cases` random inputs of each kind; a panic fails with the input.
fn hammer(parser: &Parser, cases: u32) {
    let seeds = seed_corpus(parser);
    for (path, bytes) in &seeds {
        // The seed itself parses without a panic too (whether it is accepted is each parser's
        // own test's business).
        (parser.parse)(bytes);
        let mut runner = TestRunner::new(Config {
            cases,
            failure_persistence: None,
            ..Config::default()
        });
        let edits = prop::collection::vec(edit(), 1..6);
        runner
            .run(&edits, |edits| {
                (parser.parse)(&apply(bytes.clone(), &edits));
                Ok(())
            })
            .unwrap_or_else(|e| panic!("{} on {}: {e}", parser.name, path.display()));
    }
    let mut runner = TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    });
    runner
        .run(&prop::collection::vec(any::<u8>(), 0..4096), |bytes| {
            (parser.parse)(&bytes);
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{} on arbitrary bytes: {e}", parser.name));
}

/// The process's peak resident set in bytes (Linux `VmHWM`).
fn peak_resident_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

#[test]
fn no_parser_panics_or_balloons_on_hostile_bytes() {
    // Panics are caught per case by the runner; keep their messages off the terminal.
    std::panic::set_hook(Box::new(|_| {}));
    for parser in PARSERS {
        hammer(parser, 400);
    }
    let _ = std::panic::take_hook();
    // The largest legitimate input here is a 1 MB weights file; a parser that believed a
    // header's size would have asked for gigabytes.
    if let Some(peak) = peak_resident_bytes() {
        assert!(peak < 256 << 20, "peak resident memory {} MiB", peak >> 20);
    }
}
