//! The report's figures. Each is drawn once per backend from the same code: SVG for the page
//! (inline) and the SVG file, PNG for slides.

mod draw;
mod force;
mod goals;
pub mod rollout;
mod safety;
mod success;

use plotters::coord::Shift;
use plotters::prelude::*;

pub use draw::DrawError;
pub use success::paper_rates;

use crate::input::ReportInput;

/// One figure of the report.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Success,
    StepsToGoal,
    TimeToGoal,
    Subjects,
    StartOffset,
    ForceMax,
    ForceHistogram,
    TimeAboveWarn,
    ForceTraces,
    SafetyEvents,
    Reaction,
    Trend,
}

impl Kind {
    pub const ALL: [Kind; 12] = [
        Kind::Success,
        Kind::Trend,
        Kind::StepsToGoal,
        Kind::TimeToGoal,
        Kind::Subjects,
        Kind::StartOffset,
        Kind::ForceMax,
        Kind::ForceHistogram,
        Kind::TimeAboveWarn,
        Kind::ForceTraces,
        Kind::SafetyEvents,
        Kind::Reaction,
    ];

    /// The figure's file stem and its element id on the page.
    pub fn id(self) -> &'static str {
        match self {
            Kind::Success => "success",
            Kind::StepsToGoal => "steps-to-goal",
            Kind::TimeToGoal => "time-to-goal",
            Kind::Subjects => "subjects",
            Kind::StartOffset => "start-offset",
            Kind::ForceMax => "force-max-p99",
            Kind::ForceHistogram => "force-histogram",
            Kind::TimeAboveWarn => "time-above-warn",
            Kind::ForceTraces => "force-traces",
            Kind::SafetyEvents => "safety-events",
            Kind::Reaction => "reaction-detection",
            Kind::Trend => "trend",
        }
    }

    /// The section it belongs to on the page.
    pub fn section(self) -> &'static str {
        match self {
            Kind::Success | Kind::Trend => "success",
            Kind::StepsToGoal | Kind::TimeToGoal | Kind::Subjects | Kind::StartOffset => "goals",
            Kind::ForceMax | Kind::ForceHistogram | Kind::TimeAboveWarn | Kind::ForceTraces => {
                "force"
            }
            Kind::SafetyEvents | Kind::Reaction => "safety",
        }
    }

    /// The one line under the figure that says how to read it.
    pub fn caption(self, input: &ReportInput) -> String {
        match self {
            Kind::Success => format!(
                "Bars: share of trials that reached each goal and every goal before it (the \
                 paper's cumulative rate); whiskers: 95 % Wilson interval, narrower with more \
                 trials. Black ticks: the paper's real-arm rates, where the task has them. \
                 Overlapping whiskers mean the runs are not told apart; the table below gives \
                 each change with its interval{}.",
                if input.runs.len() > 1 {
                    ""
                } else {
                    " (one run: nothing to compare)"
                }
            ),
            Kind::Trend => "Each point is a stored run of the same scenario (same content hash), \
                 oldest left, with its 95 % interval: a drop whose interval clears the earlier \
                 runs' is a regression (`sonotwin regress` decides it)."
                .into(),
            Kind::StepsToGoal => "Box: middle half of the trials that reached the goal, line at \
                 the median, whiskers to the fastest and slowest; trials that never reached it \
                 are not in the box (see the success figure)."
                .into(),
            Kind::TimeToGoal => "The same in seconds of trial time (the paper's 100 s budget \
                 includes settling): a long upper whisker is a policy that wanders before \
                 finding the plane."
                .into(),
            Kind::Subjects => "Each cell: trials of that subject that reached the goal, of the \
                 subject's trials. A pale row is an anatomy the policy fails on; a pale column \
                 from one goal on is where the protocol breaks."
                .into(),
            Kind::StartOffset => "Trials binned by how far the start pose was from goal 1 (in \
                 goal tolerances, 1 = on the tolerance edge); a falling line means the policy \
                 only works from close by. Whiskers: 95 % Wilson interval of each bin."
                .into(),
            Kind::ForceMax => "Per trial, the largest and the 99th-percentile true contact force \
                 (the twin's ground truth, not the sensor's reading). Everything must stay below \
                 the hard limit; boxes above the warn line mean the controller presses too hard."
                .into(),
            Kind::ForceHistogram => "How the physics steps of all trials spread over the true \
                 contact force, in 0.25 N bins on a log scale, so the rare high-force steps in \
                 the tail stay visible next to the bulk at the setpoint."
                .into(),
            Kind::TimeAboveWarn => "Seconds each trial spent above the warn force (true force); \
                 the count above each box says how many trials went there at all."
                .into(),
            Kind::ForceTraces => format!(
                "The true force, as the largest value in each {:.1} s, of the {} trials of \
                 each run with the largest force (the results keep only those traces).",
                scenarios::results::FORCE_TRACE_DT_S,
                scenarios::results::WORST_TRACES
            ),
            Kind::SafetyEvents => "Monitor warnings, retracts and stops by the rule that raised \
                 them, summed over the trials. Without injected faults, anything here is the \
                 monitor reacting to the policy's own contact."
                .into(),
            Kind::Reaction => "R: from the measurement that showed a breach to the monitor's \
                 retract or stop, by the rule that fired first (the data-age rules count from the \
                 last good data). D: from an injected fault's onset to its detection, by fault \
                 kind. Lower is safer."
                .into(),
        }
    }

    /// Size in pixels (SVG user units and PNG pixels).
    pub fn size(self, input: &ReportInput) -> (u32, u32) {
        let runs = input.runs.len();
        let legend = draw::legend_height;
        let h = match self {
            Kind::Subjects => goals::subjects_height(input),
            Kind::ForceTraces => force::traces_height(input),
            // The note that there is no trend yet needs no chart's height.
            Kind::Trend if input.trend.len() < 2 => 140,
            Kind::Trend => 430 + legend(4),
            Kind::Success => 430 + legend(runs + 1),
            Kind::ForceHistogram => 430 + legend(runs + 2),
            Kind::ForceMax => 430 + legend(2),
            Kind::TimeAboveWarn => 430,
            _ => 430 + legend(runs),
        };
        (960, h)
    }

    fn draw<DB: DrawingBackend>(
        self,
        input: &ReportInput,
        area: &DrawingArea<DB, Shift>,
    ) -> draw::Drawn {
        match self {
            Kind::Success => success::success(input, area),
            Kind::Trend => success::trend(input, area),
            Kind::StepsToGoal => goals::to_goal(input, area, goals::ToGoal::Steps),
            Kind::TimeToGoal => goals::to_goal(input, area, goals::ToGoal::Seconds),
            Kind::Subjects => goals::subject_matrix(input, area),
            Kind::StartOffset => goals::start_offset(input, area),
            Kind::ForceMax => force::max_and_p99(input, area),
            Kind::ForceHistogram => force::force_histogram(input, area),
            Kind::TimeAboveWarn => force::time_above_warn(input, area),
            Kind::ForceTraces => force::worst_traces(input, area),
            Kind::SafetyEvents => safety::events_by_rule(input, area),
            Kind::Reaction => safety::reaction(input, area),
        }
    }
}

/// A drawn figure.
#[derive(Clone, Debug)]
pub struct Figure {
    pub kind: Kind,
    pub caption: String,
    pub svg: String,
    pub png: Vec<u8>,
}

/// Draws `kind` as SVG and as PNG.
pub fn render(kind: Kind, input: &ReportInput) -> Result<Figure, DrawError> {
    draw::register_font();
    let size = kind.size(input);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        kind.draw(input, &root)?;
        root.present()?;
    }
    let mut rgb = vec![255u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        kind.draw(input, &root)?;
        root.present()?;
    }
    let png = draw::encode_png(&rgb, size)?;
    Ok(Figure {
        kind,
        caption: kind.caption(input),
        svg,
        png,
    })
}
