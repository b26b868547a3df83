//! Training windows drawn from a dataset with the caller's seeded RNG.
//!
//! World model: `c` consecutive context frames ending at frame `t`, a target frame `t + k` whose
//! offset `k` (frames) is drawn uniformly from the requested time range, the action a(t->t+k)
//! and the actual time offset from the time stamps. Policy: `c` context frames ending at `t`,
//! the `c` previous one-frame actions a(t-c->t-c+1) .. a(t-1->t), and for each of the next `H`
//! steps the action a(t+h->t+h+1), the active goal and the stop label (1 at a goal arrival),
//! only where every step has an active goal (directed scans before their last arrival).
//!
//! Draws are uniform over all valid windows of the selected trajectories (longer trajectories
//! give more windows), and depend only on the RNG's stream: same seed, same windows.

use rand::Rng;

use super::dataset::Dataset;
use super::error::DataError;
use super::meta::{Group, Split};
use super::trajectory::Trajectory;

/// What a world-model window looks like.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WmWindowSpec {
    /// Context frames `c` (paper: 4).
    pub context_frames: usize,
    /// Range of the time offset between the last context frame and the target, seconds.
    pub min_offset_s: f64,
    pub max_offset_s: f64,
}

/// One world-model training example (indices into the dataset and its trajectory).
#[derive(Clone, Debug, PartialEq)]
pub struct WmWindow {
    /// Index into `Dataset::trajectories`.
    pub trajectory: usize,
    /// Frame indices, oldest first; the last is `t`.
    pub context: Vec<usize>,
    pub target: usize,
    /// `times_s[target] - times_s[t]`.
    pub dt_s: f64,
    /// a(t->target), unnormalised (m, rad).
    pub action: [f64; 6],
}

/// What a policy window looks like.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolicyWindowSpec {
    pub context_frames: usize,
    /// Output steps `H`.
    pub horizon: usize,
}

/// One policy training example.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyWindow {
    pub trajectory: usize,
    /// Frame indices `t-c+1 ..= t`.
    pub context: Vec<usize>,
    /// a(t-c->t-c+1) .. a(t-1->t), oldest first (`c` of them).
    pub prev_actions: Vec<[f64; 6]>,
    /// a(t+h->t+h+1) for h in 0..H.
    pub actions: Vec<[f64; 6]>,
    /// Active goal at frame t+h.
    pub goals: Vec<usize>,
    /// Whether frame t+h is a goal arrival.
    pub stop: Vec<bool>,
}

/// Draws windows from a fixed selection of trajectories.
pub struct WindowSampler<'a> {
    dataset: &'a Dataset,
    selected: Vec<usize>,
}

impl<'a> WindowSampler<'a> {
    /// Trajectories of `split` in `groups` (all groups if empty).
    pub fn new(dataset: &'a Dataset, split: Split, groups: &[Group]) -> Result<Self, DataError> {
        let selected = dataset.indices(Some(split), groups);
        if selected.is_empty() {
            return Err(DataError::Sampler(format!(
                "no {} trajectories in groups {groups:?} in {}",
                split.name(),
                dataset.root.display()
            )));
        }
        Ok(WindowSampler { dataset, selected })
    }

    /// The selected trajectory indices.
    pub fn selected(&self) -> &[usize] {
        &self.selected
    }

    fn offset_frames(&self, spec: &WmWindowSpec) -> Result<(usize, usize), DataError> {
        if spec.context_frames == 0 {
            return Err(DataError::Sampler(
                "context_frames = 0: expected >= 1".into(),
            ));
        }
        if !(spec.min_offset_s.is_finite()
            && spec.max_offset_s.is_finite()
            && spec.min_offset_s >= 0.0
            && spec.max_offset_s >= spec.min_offset_s)
        {
            return Err(DataError::Sampler(format!(
                "offset range {}..{} s: expected 0 <= min <= max",
                spec.min_offset_s, spec.max_offset_s
            )));
        }
        let rate = self.dataset.frame_rate_hz();
        let lo = ((spec.min_offset_s * rate).round() as usize).max(1);
        let hi = ((spec.max_offset_s * rate).round() as usize).max(lo);
        Ok((lo, hi))
    }

    /// One world-model window.
    pub fn sample_wm<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        spec: &WmWindowSpec,
    ) -> Result<WmWindow, DataError> {
        let (lo, hi) = self.offset_frames(spec)?;
        let c = spec.context_frames;
        let longest = self
            .selected
            .iter()
            .map(|&i| self.dataset.trajectories[i].len())
            .max()
            .unwrap_or(0);
        // Offsets no trajectory is long enough for are left out of the draw.
        let hi = hi.min(longest.saturating_sub(c));
        if hi < lo {
            return Err(DataError::Sampler(format!(
                "no trajectory has {c} context frames plus an offset of {lo} frames ({} s)",
                spec.min_offset_s
            )));
        }
        let k = rng.gen_range(lo..=hi);
        let starts = |t: &Trajectory| t.len().saturating_sub(k + c - 1);
        let total: usize = self
            .selected
            .iter()
            .map(|&i| starts(&self.dataset.trajectories[i]))
            .sum();
        let mut r = rng.gen_range(0..total);
        for &i in &self.selected {
            let tr = &self.dataset.trajectories[i];
            let n = starts(tr);
            if r < n {
                let last = r + c - 1;
                return Ok(wm_window(tr, i, c, last, last + k));
            }
            r -= n;
        }
        unreachable!("r < total = sum of the counts")
    }

    /// Every world-model window with target offset nearest `offset_s`, context ending every
    /// `every_frames` frames (evaluation at fixed horizons; deterministic, no RNG).
    pub fn wm_windows_at(
        &self,
        context_frames: usize,
        offset_s: f64,
        every_frames: usize,
    ) -> Vec<WmWindow> {
        let c = context_frames.max(1);
        let k = ((offset_s * self.dataset.frame_rate_hz()).round() as usize).max(1);
        let mut out = Vec::new();
        for &i in &self.selected {
            let tr = &self.dataset.trajectories[i];
            let mut last = c - 1;
            while last + k < tr.len() {
                out.push(wm_window(tr, i, c, last, last + k));
                last += every_frames.max(1);
            }
        }
        out
    }

    /// Valid last-context frames `t` of a policy window in `tr`: `c <= t`, `t + H < len`, and
    /// frame `t + H - 1` is at or before the last goal arrival.
    fn policy_range(tr: &Trajectory, spec: &PolicyWindowSpec) -> Option<(usize, usize)> {
        let last_arrival = tr.meta.goal_arrivals.last()?.frame;
        let lo = spec.context_frames;
        let hi_len = tr.len().checked_sub(spec.horizon + 1)?;
        let hi_goal = (last_arrival + 1).checked_sub(spec.horizon)?;
        let hi = hi_len.min(hi_goal);
        (lo <= hi).then_some((lo, hi))
    }

    /// One policy window (only from trajectories with goal arrivals).
    pub fn sample_policy<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        spec: &PolicyWindowSpec,
    ) -> Result<PolicyWindow, DataError> {
        if spec.context_frames == 0 || spec.horizon == 0 {
            return Err(DataError::Sampler(
                "policy windows need context_frames >= 1 and horizon >= 1".into(),
            ));
        }
        let count = |i: usize| {
            Self::policy_range(&self.dataset.trajectories[i], spec)
                .map_or(0, |(lo, hi)| hi - lo + 1)
        };
        let total: usize = self.selected.iter().map(|&i| count(i)).sum();
        if total == 0 {
            return Err(DataError::Sampler(format!(
                "no trajectory has a goal-directed stretch of {} context + {} horizon frames",
                spec.context_frames, spec.horizon
            )));
        }
        let mut r = rng.gen_range(0..total);
        for &i in &self.selected {
            let n = count(i);
            if r < n {
                let tr = &self.dataset.trajectories[i];
                let (lo, _) = Self::policy_range(tr, spec).expect("count > 0");
                return Ok(policy_window(tr, i, spec, lo + r));
            }
            r -= n;
        }
        unreachable!("r < total = sum of the counts")
    }
}

fn wm_window(tr: &Trajectory, index: usize, c: usize, last: usize, target: usize) -> WmWindow {
    WmWindow {
        trajectory: index,
        context: (last + 1 - c..=last).collect(),
        target,
        dt_s: tr.times_s[target] - tr.times_s[last],
        action: tr.relative_motion(last, target),
    }
}

fn policy_window(tr: &Trajectory, index: usize, spec: &PolicyWindowSpec, t: usize) -> PolicyWindow {
    let c = spec.context_frames;
    let steps = t..t + spec.horizon;
    PolicyWindow {
        trajectory: index,
        context: (t + 1 - c..=t).collect(),
        prev_actions: (t - c..t).map(|f| tr.relative_motion(f, f + 1)).collect(),
        actions: steps
            .clone()
            .map(|f| tr.relative_motion(f, f + 1))
            .collect(),
        goals: steps
            .clone()
            .map(|f| tr.active_goal(f).expect("inside the directed stretch"))
            .collect(),
        stop: steps.map(|f| tr.is_arrival(f)).collect(),
    }
}
