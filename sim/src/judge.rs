//! The twin's `GoalJudge`: phantom ground truth of the goal planes at the true probe pose.

use std::sync::Arc;

use controllers::{GoalJudge, GoalVerdict, GroundTruth, PortError};
use nalgebra::Isometry3;
use phantoms::goals::{self, GoalInstant, GoalTolerances, Task, ViewGeometry};
use phantoms::Phantom;

use crate::ports::SharedTwin;

pub struct PhantomJudge {
    twin: SharedTwin,
    phantom: Arc<Phantom>,
    task: Task,
    tolerances: GoalTolerances,
    base_from_phantom: Isometry3<f64>,
}

impl PhantomJudge {
    pub fn new(
        twin: SharedTwin,
        phantom: Arc<Phantom>,
        task: Task,
        tolerances: GoalTolerances,
        base_from_phantom: Isometry3<f64>,
    ) -> Self {
        PhantomJudge {
            twin,
            phantom,
            task,
            tolerances,
            base_from_phantom,
        }
    }

    /// The probe in the phantom frame, the tissue's indentation and the twin's time: the truth a
    /// labeller scores candidate motions from.
    pub fn probe_in_phantom(&self) -> (Isometry3<f64>, f64, f64) {
        let (_, pose, indentation_m, time_s) = self.state();
        (pose, indentation_m, time_s)
    }

    /// Goal `goal_index` at `time_s`, for scoring many probe poses against one instant.
    pub fn goal_instant(&self, goal_index: usize, time_s: f64) -> Result<GoalInstant, PortError> {
        GoalInstant::new(
            &self.phantom,
            self.task,
            goal_index,
            time_s,
            &ViewGeometry::default(),
        )
        .map_err(|e| PortError::Other {
            port: "judge",
            detail: e.to_string(),
        })
    }

    pub fn phantom(&self) -> &Phantom {
        &self.phantom
    }

    pub fn tolerances(&self) -> &GoalTolerances {
        &self.tolerances
    }

    fn state(&self) -> (Isometry3<f64>, Isometry3<f64>, f64, f64) {
        let t = self.twin.borrow();
        let base_pose = t.true_probe_pose();
        (
            base_pose,
            self.base_from_phantom.inverse() * base_pose,
            t.last_contact().indentation_m,
            t.time_s(),
        )
    }

    fn verdict(&self, goal_index: usize) -> Result<(GoalVerdict, Isometry3<f64>, f64), PortError> {
        if goal_index >= self.task.goal_count() {
            return Err(PortError::Other {
                port: "judge",
                detail: format!("goal {goal_index} does not exist for {:?}", self.task),
            });
        }
        let (base_pose, pose, indentation_m, time_s) = self.state();
        let v = goals::evaluate(
            &self.phantom,
            self.task,
            goal_index,
            &pose,
            indentation_m,
            time_s,
            &self.tolerances,
        );
        Ok((
            GoalVerdict {
                reached: v.reached,
                distance: v.distance,
            },
            base_pose,
            time_s,
        ))
    }
}

impl GoalJudge for PhantomJudge {
    fn judge(&mut self, goal_index: usize) -> Result<GoalVerdict, PortError> {
        self.verdict(goal_index).map(|(v, _, _)| v)
    }

    fn ground_truth(&mut self, goal_index: usize) -> Option<GroundTruth> {
        let (v, base_pose, time_s) = self.verdict(goal_index).ok()?;
        let goal = goals::target_pose(&self.phantom, self.task, goal_index, time_s);
        Some(GroundTruth {
            goal_distance: v.distance,
            goal_reached: v.reached,
            true_tcp_pose: base_pose,
            goal_tcp_pose: self.base_from_phantom * goal,
        })
    }
}
