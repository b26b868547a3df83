//! Goals without ground truth: on hardware nobody knows the true pose, so each stop of the
//! policy is judged by the served twin (CI), by the operator at the terminal, or accepted and
//! recorded for labelling afterwards (`sonotwin label`). Whoever judges, every stop is recorded
//! with the frame the judge was shown.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::io::{BufRead, Write};
use std::rc::Rc;

use controllers::{Clock, GoalJudge, GoalVerdict, GroundTruth, PortError};

use super::session::{save_frame_png, LastFrame, RecordedStop, TrialRecorder};

/// The operator's side of the terminal: questions asked, answers read, news told.
pub trait Console {
    /// Shows `prompt` and returns the answer, trimmed and lower-cased (`None`: no more input).
    fn ask(&mut self, prompt: &str) -> Option<String>;
    /// Tells the operator something.
    fn say(&mut self, text: &str);
}

/// The terminal: prompts on stderr (stdout stays for tables), answers a line from stdin.
pub struct TerminalConsole;

impl Console for TerminalConsole {
    fn ask(&mut self, prompt: &str) -> Option<String> {
        let mut err = std::io::stderr();
        let _ = write!(err, "{prompt} ");
        let _ = err.flush();
        let mut line = String::new();
        match std::io::stdin().lock().read_line(&mut line) {
            Ok(0) | Err(_) => None,
            Ok(_) => Some(line.trim().to_ascii_lowercase()),
        }
    }

    fn say(&mut self, text: &str) {
        eprintln!("{text}");
    }
}

/// Answers given in advance (tests, and `--yes` runs where only the between-trials waits ask),
/// with everything said kept for inspection.
#[derive(Default)]
pub struct ScriptedConsole {
    pub answers: VecDeque<String>,
    pub said: Vec<String>,
    pub asked: Vec<String>,
}

impl Console for ScriptedConsole {
    fn ask(&mut self, prompt: &str) -> Option<String> {
        self.asked.push(prompt.to_string());
        self.answers.pop_front()
    }

    fn say(&mut self, text: &str) {
        tracing::info!("{text}");
        self.said.push(text.to_string());
    }
}

pub type SharedConsole = Rc<RefCell<dyn Console>>;

/// Who gives the verdicts.
pub enum Verdicts {
    /// The served twin over its station (privileged truth too, for scripted experts).
    Served(drivers::station::ServedJudge),
    Operator(SharedConsole),
    /// The policy's word, recorded for `sonotwin label`.
    Record,
}

impl Verdicts {
    pub fn label(&self) -> &'static str {
        match self {
            Verdicts::Served(_) => "served",
            Verdicts::Operator(_) => "operator",
            Verdicts::Record => "record",
        }
    }
}

/// The loop's judge in a deployment: asks [`Verdicts`] and records every stop with its frame.
pub struct SessionJudge<C> {
    pub verdicts: Verdicts,
    pub recorder: Rc<RefCell<TrialRecorder>>,
    pub last_frame: LastFrame,
    pub clock: C,
    pub trial: u32,
    pub goal_names: Vec<String>,
    stops: usize,
}

impl<C: Clock> SessionJudge<C> {
    pub fn new(
        verdicts: Verdicts,
        recorder: Rc<RefCell<TrialRecorder>>,
        last_frame: LastFrame,
        clock: C,
        trial: u32,
        goal_names: Vec<String>,
    ) -> Self {
        SessionJudge {
            verdicts,
            recorder,
            last_frame,
            clock,
            trial,
            goal_names,
            stops: 0,
        }
    }

    fn ask_operator(
        console: &SharedConsole,
        trial: u32,
        goal: &str,
        frame: Option<&str>,
    ) -> GoalVerdict {
        let mut c = console.borrow_mut();
        let shown = frame.map_or_else(
            || "no frame was captured".to_string(),
            |f| format!("frame: {f}"),
        );
        c.say(&format!(
            "trial {trial}: the policy stopped for goal \"{goal}\" ({shown})"
        ));
        loop {
            match c.ask("  is the goal plane in view? [y/n]").as_deref() {
                Some("y" | "yes") => {
                    return GoalVerdict {
                        reached: true,
                        distance: f64::NAN,
                    }
                }
                // No answer (input closed) is a rejection: never a goal nobody confirmed.
                Some("n" | "no") | None => {
                    return GoalVerdict {
                        reached: false,
                        distance: f64::NAN,
                    }
                }
                Some(other) => c.say(&format!("  \"{other}\": answer y or n")),
            }
        }
    }
}

impl<C: Clock> GoalJudge for SessionJudge<C> {
    fn judge(&mut self, goal_index: usize) -> Result<GoalVerdict, PortError> {
        let time_s = self.clock.now_s();
        let frame = self.last_frame.borrow().clone();
        let saved = match &frame {
            Some(f) => {
                let (abs, rel) = self
                    .recorder
                    .borrow()
                    .stop_frame_path(goal_index, self.stops);
                match save_frame_png(&abs, f) {
                    Ok(()) => {
                        self.recorder.borrow_mut().saved(abs);
                        Some(rel)
                    }
                    Err(e) => {
                        tracing::warn!("stop frame not saved: {e:#}");
                        None
                    }
                }
            }
            None => None,
        };
        self.stops += 1;
        let goal = self
            .goal_names
            .get(goal_index)
            .cloned()
            .unwrap_or_else(|| format!("{}", goal_index + 1));
        let verdict = match &mut self.verdicts {
            Verdicts::Served(j) => j.judge(goal_index)?,
            Verdicts::Operator(console) => {
                Self::ask_operator(console, self.trial, &goal, saved.as_deref())
            }
            Verdicts::Record => GoalVerdict {
                reached: true,
                distance: f64::NAN,
            },
        };
        self.recorder.borrow_mut().record_stop(&RecordedStop {
            trial: self.trial,
            goal: goal_index,
            time_s,
            frame: saved,
            reached: verdict.reached,
            judge: self.verdicts.label().into(),
        });
        Ok(verdict)
    }

    fn ground_truth(&mut self, goal_index: usize) -> Option<GroundTruth> {
        match &mut self.verdicts {
            Verdicts::Served(j) => j.ground_truth(goal_index),
            _ => None,
        }
    }
}
