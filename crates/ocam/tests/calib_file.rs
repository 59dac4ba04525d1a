//! `calib_results.txt` reading and writing against the toolbox's real files.

mod common;

use common::REAL_FILES;
use ocam::{CalibErrorKind, OcamModel, Precision};
use proptest::prelude::*;

#[test]
fn real_files_parse_to_their_numbers() {
    let m = OcamModel::parse(REAL_FILES[0].1).unwrap();
    assert_eq!(
        m.ss(),
        &[
            -7.463674e+02,
            0.0,
            8.872435e-04,
            -1.024379e-06,
            9.406640e-10
        ]
    );
    assert_eq!(m.invpol().len(), 13);
    assert_eq!(m.invpol()[0], 976.011496);
    assert_eq!(m.invpol()[12], 31.134605);
    assert_eq!(m.centre(), [630.102940, 958.314910]);
    assert_eq!(m.affine(), [0.996974, -0.014257, 0.013102]);
    assert_eq!((m.height(), m.width()), (1208, 1920));
}

#[test]
fn toolbox_format_writes_the_files_back_byte_for_byte() {
    for (name, text) in REAL_FILES {
        let m = OcamModel::parse(text).unwrap();
        assert_eq!(m.to_calib_string(Precision::Toolbox), text, "{name}");
    }
}

#[test]
fn round_trip_precision_gives_back_the_same_f64s() {
    for (name, text) in REAL_FILES {
        let m = OcamModel::parse(text).unwrap();
        // A refit has coefficients with more than 6 digits.
        let refit = m.fit_invpol(14).unwrap().model;
        let back = OcamModel::parse(&refit.to_calib_string(Precision::RoundTrip)).unwrap();
        assert_eq!(back, refit, "{name}");
    }
}

#[test]
fn every_truncation_is_an_error() {
    for (name, text) in REAL_FILES {
        // Dropping only the final blank line keeps every value line whole: that is the same
        // file. Every shorter prefix cuts a value line or loses one and must fail.
        let complete = text.len() - 1;
        assert_eq!(
            OcamModel::parse(&text[..complete]).unwrap(),
            OcamModel::parse(text).unwrap()
        );
        for end in 0..complete {
            let err = OcamModel::parse(&text[..end]);
            assert!(
                err.is_err(),
                "{name}: prefix of {end} bytes parsed: {err:?}"
            );
        }
    }
}

fn with_line(text: &str, line: usize, replacement: &str) -> String {
    let mut lines: Vec<&str> = text.split('\n').collect();
    lines[line - 1] = replacement;
    lines.join("\n")
}

#[test]
fn malformed_values_name_their_line_and_problem() {
    let text = REAL_FILES[1].1; // fisheye_640x480: ss on line 3, invpol 7, centre 11, affine 15, size 19
    let case = |line: usize, replacement: &str| {
        OcamModel::parse(&with_line(text, line, replacement)).unwrap_err()
    };
    // A file whose line `line` is `replacement` refused at that line as an invalid model.
    let invalid = |line: usize, replacement: &str| {
        let e = case(line, replacement);
        assert_eq!(e.line, line, "{e}");
        let message = e.to_string();
        match e.kind {
            CalibErrorKind::Invalid(m) => (m, message),
            _ => panic!("not an invalid model: {message}"),
        }
    };
    let e = case(
        3,
        "5 -3.258881e+02 0.000000e+00 8.612196e-04 -3.553896e-08 ",
    );
    assert_eq!(e.line, 3);
    assert!(
        matches!(
            e.kind,
            CalibErrorKind::WrongCount {
                expected: 5,
                found: 4,
                ..
            }
        ),
        "{e}"
    );
    let e = case(7, "11 407.216320 abc");
    assert_eq!(e.line, 7);
    assert!(
        matches!(&e.kind, CalibErrorKind::NotANumber { token, .. } if token == "abc"),
        "{e}"
    );
    assert_eq!(
        e.to_string(),
        "line 7: inverse-polynomial (invpol) line: \"abc\" is not a number"
    );
    let e = case(11, "261.744395 NaN");
    assert_eq!(
        (e.line, &e.kind),
        (11, &CalibErrorKind::NonFinite(ocam_section_centre()))
    );
    let e = case(11, "inf 326.939156");
    assert_eq!(e.line, 11);
    assert!(matches!(e.kind, CalibErrorKind::NonFinite(_)));
    let e = case(3, "x -3.258881e+02");
    assert!(matches!(e.kind, CalibErrorKind::BadLength { .. }), "{e}");
    let e = case(3, "0");
    assert!(matches!(e.kind, CalibErrorKind::BadLength { .. }), "{e}");
    let e = case(3, "1000000000000 1.0");
    assert!(matches!(e.kind, CalibErrorKind::BadLength { .. }), "{e}");
    let (m, e) = invalid(15, "1.0 2.0 0.5");
    assert!(matches!(m, ocam::ModelError::SingularAffine(_)), "{e}");
    assert!(e.contains("c - d*e"), "{e}");
    // Not singular but ill-conditioned (1 / det is finite): sigma = 1 and 1e-300.
    let e = case(15, "1e-300 0 0");
    assert_eq!(e.line, 15);
    assert!(
        matches!(e.kind, CalibErrorKind::Invalid(ocam::ModelError::IllConditionedAffine(k))
            if (k / 1e300 - 1.0).abs() < 1e-12),
        "{e}"
    );
    assert!(
        e.to_string()
            .ends_with("ill-conditioned affine: condition number 1.000e300 above 1e3"),
        "{e}"
    );
    // A real lens's affine is near the identity (condition number of [[1.02, 0.01],
    // [-0.02, 1]]: 1.0224 by NumPy) and loads.
    assert!(OcamModel::parse(&with_line(text, 15, "1.02 0.01 -0.02")).is_ok());
    let (m, e) = invalid(19, "0 640");
    assert!(matches!(m, ocam::ModelError::ZeroSize), "{e}");
    let e = case(19, "480 -640");
    assert!(matches!(e.kind, CalibErrorKind::NotANumber { .. }), "{e}");
    let (m, e) = invalid(3, "2 3.0 1.0");
    assert!(matches!(m, ocam::ModelError::NonNegativeA0(_)), "{e}");
    let e = case(21, "1 2");
    assert_eq!((e.line, &e.kind), (21, &CalibErrorKind::TrailingContent));
    let e = OcamModel::parse("").unwrap_err();
    assert_eq!(
        e.to_string(),
        "line 1: file ends before the direct-polynomial (ss) line"
    );
    let e = OcamModel::parse_bytes(b"#c\n\n5 \xff\n").unwrap_err();
    assert_eq!((e.line, &e.kind), (3, &CalibErrorKind::NotText));
}

fn ocam_section_centre() -> ocam::CalibSection {
    ocam::CalibSection::Centre
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// Random byte edits never panic; a letter put into a number is always an error.
    #[test]
    fn random_edits_never_panic(file in 0usize..3, edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..6)) {
        let mut bytes = REAL_FILES[file].1.as_bytes().to_vec();
        for (at, b) in &edits {
            let i = at.index(bytes.len());
            bytes[i] = *b;
        }
        let _ = OcamModel::parse_bytes(&bytes);
    }

    #[test]
    fn a_letter_in_a_number_is_an_error(file in 0usize..3, at in any::<prop::sample::Index>(), letter in "[g-zG-Z]") {
        let text = REAL_FILES[file].1;
        let digits: Vec<usize> = text
            .char_indices()
            .filter(|&(i, ch)| ch.is_ascii_digit() && !text[..i].rsplit('\n').next().unwrap_or("").starts_with('#'))
            .map(|(i, _)| i)
            .collect();
        let i = digits[at.index(digits.len())];
        let edited = format!("{}{}{}", &text[..i], letter, &text[i + 1..]);
        prop_assert!(OcamModel::parse(&edited).is_err());
    }
}
