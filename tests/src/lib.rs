//! End-to-end tests across relume's crates live in `tests/`.
