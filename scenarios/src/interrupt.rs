//! Ctrl-C and SIGTERM: a process-wide "stop requested" flag.
//!
//! Long commands (campaigns, the served twin) poll [`requested`] between units of work: they stop
//! starting new ones, finish or abandon the running ones cleanly (the probe lifted), and write what
//! finished, marked as partial. A second signal exits at once (status 130) for a user who means it.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::Once;

static REQUESTED: AtomicBool = AtomicBool::new(false);
static SIGNALS: AtomicU32 = AtomicU32::new(0);
static INSTALL: Once = Once::new();

/// Installs the handler (idempotent). Without it, SIGINT kills the process as usual.
pub fn install() {
    INSTALL.call_once(|| {
        let installed = ctrlc::set_handler(|| {
            let n = SIGNALS.fetch_add(1, Ordering::SeqCst) + 1;
            REQUESTED.store(true, Ordering::SeqCst);
            if n == 1 {
                eprintln!(
                    "\ninterrupted: stopping cleanly and writing what finished (a campaign \
                     finishes its running trials first); press Ctrl-C again to quit at once"
                );
            } else {
                eprintln!("\ninterrupted twice: quitting without writing results");
                std::process::exit(130);
            }
        });
        if let Err(e) = installed {
            tracing::warn!("cannot handle Ctrl-C ({e}); an interrupt will lose unfinished work");
        }
    });
}

/// Whether a stop was requested by a signal.
pub fn requested() -> bool {
    REQUESTED.load(Ordering::SeqCst)
}
