//! The body of the `protocol` fuzz target, as a plain function: `cargo fuzz` drives it from
//! `fuzz_targets/protocol.rs` (nightly, libFuzzer), and `tests/corpus.rs` replays every input of
//! the committed corpus (and any crash artifacts) through it on stable, which is what CI runs.
//!
//! It feeds what a hostile or broken peer can send: arbitrary bytes in arbitrary chunks through
//! the bounded line codec, every line through both decoders, and every decoded message back
//! through its encoder.
//!
//! Invariants: no panic; the codec never buffers more than its limit; whatever decodes
//! re-encodes to text that decodes to the same wire form.

use drivers::realman::codec::{LineCodec, LineEvent};
use drivers::realman::message::{Command, Reply};

/// One fuzz input. The first byte picks the line limit and the chunk size, so short inputs
/// exercise the oversized-line path and chunk boundaries everywhere. Panics on a broken
/// invariant.
pub fn protocol(data: &[u8]) {
    let Some((&control, rest)) = data.split_first() else {
        return;
    };
    let limit = 16 + (control as usize) * 8;
    let chunk = 1 + (control as usize % 61);
    let mut codec = LineCodec::new(limit);
    for piece in rest.chunks(chunk) {
        for ev in codec.feed(piece) {
            if let LineEvent::Line(line) = ev {
                assert!(line.len() <= limit);
                if let Ok(c) = Command::decode(&line) {
                    let text = c.encode().expect("decoded commands are encodable");
                    let again = Command::decode(text.as_bytes()).expect("own encoding decodes");
                    assert_eq!(again.encode().unwrap(), text);
                }
                if let Ok(r) = Reply::decode(&line) {
                    if let Ok(text) = r.encode() {
                        let again = Reply::decode(text.as_bytes()).expect("own encoding decodes");
                        assert_eq!(again.encode().unwrap(), text);
                    }
                }
            }
        }
        assert!(codec.buffered_bytes() <= codec.max_line_bytes());
    }
}
