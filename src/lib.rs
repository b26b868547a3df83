//! The Sonotwin application: the CLI's subcommands, each a thin command that parses its
//! arguments, calls the campaign engine (`scenarios`) or a library crate, and prints. The binary
//! (`src/main.rs`) only parses arguments and dispatches here, so the end-to-end tests in
//! `tests/` drive exactly what users run.

pub mod cmd;
pub mod output;
