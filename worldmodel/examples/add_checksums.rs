//! Appends a `[checksums]` table to every checkpoint TOML in a folder (default `checkpoints/`)
//! that lacks one, leaving the weights and the rest of the TOML byte for byte as they are. Run it
//! after replacing weights by hand (delete the old table first):
//! `cargo run -p worldmodel --example add_checksums [-- DIR]`.

use std::path::PathBuf;

use worldmodel::checkpoint::{checkpoint_paths, checksums_toml};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args_os().nth(1).map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../checkpoints"),
        PathBuf::from,
    );
    let mut weights: Vec<PathBuf> = std::fs::read_dir(&dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .collect();
    weights.sort();
    for w in weights {
        let (_, config) = checkpoint_paths(&w);
        let text = std::fs::read_to_string(&config)?;
        if text.contains("[checksums") {
            println!("{}: has checksums", config.display());
            continue;
        }
        let text = if text.ends_with('\n') {
            text
        } else {
            text + "\n"
        };
        std::fs::write(&config, text + &checksums_toml(&w)?)?;
        println!("{}: added", config.display());
    }
    Ok(())
}
