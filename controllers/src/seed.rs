//! Seed derivation shared by every random component (see `conventions.md`, Randomness).
//!
//! One `u64` per scenario; each trial derives its seed from it and the trial index; each
//! component derives its own stream from the trial seed *by name*, so adding a component never
//! changes the draws of the others.

/// The SplitMix64 golden-ratio increment.
pub const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// SplitMix64 step: a cheap, well-mixed bijection on `u64`.
pub fn mix64(z: u64) -> u64 {
    finalise64(z.wrapping_add(GOLDEN))
}

/// SplitMix64's output finaliser alone (what combiners that add their own increment use).
pub fn finalise64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of trial `index` of a scenario with seed `scenario_seed`.
pub fn trial_seed(scenario_seed: u64, index: u64) -> u64 {
    mix64(scenario_seed ^ mix64(index.wrapping_add(0x5EED)))
}

/// The seed of the component called `name` within a trial (FNV-1a of the name, then mixed).
pub fn stream_seed(trial_seed: u64, name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.as_bytes() {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    mix64(trial_seed ^ h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_by_name_and_are_stable() {
        let t = trial_seed(42, 3);
        assert_eq!(t, trial_seed(42, 3));
        assert_ne!(trial_seed(42, 3), trial_seed(42, 4));
        assert_ne!(stream_seed(t, "start_pose"), stream_seed(t, "sensor_noise"));
        assert_eq!(stream_seed(t, "start_pose"), stream_seed(t, "start_pose"));
    }
}
