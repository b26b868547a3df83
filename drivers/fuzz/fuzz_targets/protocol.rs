//! Fuzzes what a hostile or broken peer can send to the RealMan protocol parser; the body and
//! its invariants are [`drivers_fuzz::protocol`] (shared with the stable corpus replay in
//! `tests/corpus.rs`).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| drivers_fuzz::protocol(data));
