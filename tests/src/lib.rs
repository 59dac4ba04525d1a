//! Workspace-level integration tests live in `tests/tests/`; data in `tests/data/`.
