//! The Gymnasium action: one discrete index for the paper's (axis, bin) or stop.
//!
//! `0` is stop (the active goal is reached); `1 + 5 * axis + bin` moves, with axes in
//! [`Axis::ALL`] order (x, y, z, rx, ry, rz) and bins in [`Bin::ALL`] order (large -, small -,
//! none, small +, large +). 31 actions in all.

use controllers::primitives::{Axis, Bin};
use controllers::Decision;

/// How many actions there are.
pub const ACTION_COUNT: usize = 1 + 6 * 5;

/// The action index of `decision` (every stop is index 0).
pub fn index_of(decision: &Decision) -> usize {
    if decision.stop {
        0
    } else {
        1 + 5 * decision.axis.index() + decision.bin as usize
    }
}

/// The decision of action `index`, or what was expected.
pub fn decision_of(index: i64) -> Result<Decision, String> {
    let bad = || {
        format!("action {index}: expected an integer in 0..{ACTION_COUNT} (0 = stop, 1 + 5 * axis + bin = move)")
    };
    let i = usize::try_from(index).map_err(|_| bad())?;
    if i == 0 {
        return Ok(Decision {
            axis: Axis::X,
            bin: Bin::None,
            stop: true,
        });
    }
    if i >= ACTION_COUNT {
        return Err(bad());
    }
    let (axis, bin) = ((i - 1) / 5, (i - 1) % 5);
    Ok(Decision {
        axis: Axis::ALL[axis],
        bin: Bin::ALL[bin],
        stop: false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_action_round_trips_and_out_of_range_is_refused() {
        for i in 0..ACTION_COUNT as i64 {
            let d = decision_of(i).unwrap();
            assert_eq!(index_of(&d) as i64, i);
        }
        assert_eq!(decision_of(1).unwrap().bin, Bin::LargeNeg);
        assert_eq!(decision_of(30).unwrap().axis, Axis::Rz);
        assert_eq!(decision_of(30).unwrap().bin, Bin::LargePos);
        for bad in [-1, 31, i64::MAX] {
            let e = decision_of(bad).unwrap_err();
            assert!(e.contains(&format!("action {bad}")), "{e}");
        }
    }
}
