//! Workspace-level integration tests live in `tests/tests/`, their data in `tests/data/`; the
//! library holds what they share with the fuzz targets: every file parser behind one signature
//! ([`parsers`]).

pub mod parsers;
