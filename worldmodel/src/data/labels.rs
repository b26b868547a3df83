//! `<id>/labels.csv`: optional per-frame action labels given by an expert rather than derived
//! from the recorded poses.
//!
//! Behaviour cloning learns from the states the expert visits; the learner's own mistakes take it
//! to states the expert never showed (covariate shift), and a policy that sees its own previous
//! actions learns to repeat them. DAgger (Ross et al. 2011) fixes both by running the learner and
//! asking the expert what it would have done at every state visited. Those answers are not the
//! motion that was executed, so they cannot come from the poses: this file holds them.
//!
//! Header `goal,axis,bin,stop`, one row per frame (row `i` = frame `i`):
//! - `goal`: the active goal (0-based, below the number of `goal_names`), or `-1` where the task
//!   is done (the frame has no label);
//! - `axis`: 0..6 for x y z rx ry rz, the axis the expert would move along;
//! - `bin`: 0..5 for large- small- none small+ large+ on that axis;
//! - `stop`: 1 where the expert would stop (the goal is reached), else 0.

use std::path::Path;

use super::error::DataError;

pub const LABELS_FILE: &str = "labels.csv";
pub const LABELS_HEADER: &str = "goal,axis,bin,stop";

/// The expert's answer at one frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameLabel {
    /// Active goal; `None` once the task is done (the frame is then unlabelled).
    pub goal: Option<usize>,
    pub axis: u8,
    pub bin: u8,
    pub stop: bool,
}

pub fn encode(labels: &[FrameLabel]) -> String {
    let mut s = String::with_capacity(16 * (labels.len() + 1));
    s.push_str(LABELS_HEADER);
    s.push('\n');
    for l in labels {
        let goal = l.goal.map_or(-1, |g| g as i64);
        s.push_str(&format!(
            "{goal},{},{},{}\n",
            l.axis,
            l.bin,
            u8::from(l.stop)
        ));
    }
    s
}

/// Parses `labels.csv`; `goal_count` bounds the goal column (the trajectory's `goal_names`).
pub fn decode(path: &Path, text: &str, goal_count: usize) -> Result<Vec<FrameLabel>, DataError> {
    let line_err = |line: usize, message: String| DataError::Line {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    match lines.next() {
        Some((_, h)) if h.trim().trim_start_matches('\u{feff}') == LABELS_HEADER => {}
        Some((i, h)) => {
            return Err(line_err(
                i + 1,
                format!("header `{}`: expected `{LABELS_HEADER}`", h.trim()),
            ))
        }
        None => {
            return Err(line_err(
                1,
                format!("empty file: expected the header `{LABELS_HEADER}`"),
            ))
        }
    }
    let mut out = Vec::new();
    for (i, raw) in lines {
        let line = i + 1;
        let cells: Vec<&str> = raw.trim().split(',').map(str::trim).collect();
        if cells.len() != 4 {
            return Err(line_err(
                line,
                format!("{} values: expected 4 ({LABELS_HEADER})", cells.len()),
            ));
        }
        let int = |k: usize, name: &str, lo: i64, hi: i64, what: &str| -> Result<i64, DataError> {
            match cells[k].parse::<i64>() {
                Ok(v) if (lo..=hi).contains(&v) => Ok(v),
                _ => Err(line_err(
                    line,
                    format!("column `{name}` = {:?}: expected {what}", cells[k]),
                )),
            }
        };
        let goal = int(
            0,
            "goal",
            -1,
            goal_count as i64 - 1,
            &format!("-1 (done) or a goal index below {goal_count} (goal_names in meta.toml)"),
        )?;
        let axis = int(1, "axis", 0, 5, "0..=5 (x y z rx ry rz)")?;
        let bin = int(2, "bin", 0, 4, "0..=4 (large- small- none small+ large+)")?;
        let stop = int(3, "stop", 0, 1, "0 or 1")?;
        out.push(FrameLabel {
            goal: usize::try_from(goal).ok(),
            axis: axis as u8,
            bin: bin as u8,
            stop: stop == 1,
        });
    }
    Ok(out)
}

pub fn read(path: &Path, goal_count: usize) -> Result<Vec<FrameLabel>, DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    decode(path, &text, goal_count)
}

pub fn write(path: &Path, labels: &[FrameLabel]) -> Result<(), DataError> {
    std::fs::write(path, encode(labels)).map_err(|e| DataError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_named_errors() {
        let labels = vec![
            FrameLabel {
                goal: Some(0),
                axis: 1,
                bin: 3,
                stop: false,
            },
            FrameLabel {
                goal: Some(1),
                axis: 5,
                bin: 2,
                stop: true,
            },
            FrameLabel {
                goal: None,
                axis: 0,
                bin: 2,
                stop: false,
            },
        ];
        let p = Path::new("t/labels.csv");
        assert_eq!(decode(p, &encode(&labels), 2).unwrap(), labels);
        let e = decode(p, "goal,axis,bin,stop\n0,6,2,0\n", 2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("`axis`"), "{e}");
        let e = decode(p, "goal,axis,bin,stop\n2,0,2,0\n", 2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("`goal`") && e.contains("below 2"), "{e}");
        let e = decode(p, "goal,axis,bin\n", 2).unwrap_err().to_string();
        assert!(e.contains("header"), "{e}");
        let e = decode(p, "goal,axis,bin,stop\n0,1,2\n", 2)
            .unwrap_err()
            .to_string();
        assert!(e.contains("3 values"), "{e}");
        assert!(decode(p, "", 2).is_err());
    }
}
