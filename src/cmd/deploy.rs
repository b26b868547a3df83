//! The real arm from the command line: `sonotwin run` of a scenario with `[arm] driver =
//! "realman"` (a recorded session, one trial at a time), `sonotwin preflight` (the checks
//! alone) and `sonotwin label` (verdicts afterwards for a session recorded with
//! `[judge] kind = "record"`).

use std::cell::RefCell;
use std::path::PathBuf;
use std::rc::Rc;

use anyhow::{bail, Result};
use scenarios::deploy::judges::{SharedConsole, TerminalConsole};
use scenarios::scenario::{ArmSpec, Scenario};

use crate::output::OutputPath;

/// Flags that point a deployment scenario at another controller or station.
#[derive(clap::Args, Debug, Default, Clone)]
pub struct ArmFlags {
    /// The controller's `host:port` instead of the scenario's `[arm] addr`.
    #[arg(long, value_name = "HOST:PORT")]
    pub arm_addr: Option<String>,
    /// The served twin's station instead of the scenario's `[arm] station`.
    #[arg(long, value_name = "HOST:PORT")]
    pub station: Option<String>,
    /// Run a deployment scenario on the in-process twin instead (the B-mode renderer, the
    /// phantom judge, the same trials and seeds): what the arm should do, to compare with it.
    #[arg(long, conflicts_with_all = ["arm_addr", "station"])]
    pub on_twin: bool,
}

impl ArmFlags {
    /// Applies the flags to a realman scenario; on the twin they are refused.
    pub fn apply(&self, scenario: &mut Scenario) -> Result<()> {
        if self.on_twin {
            if !matches!(scenario.arm, ArmSpec::Realman(_)) {
                bail!("--on-twin: {} already runs on the twin", scenario.origin());
            }
            scenario.arm = ArmSpec::Twin;
            scenario.imager = scenarios::scenario::ImagerSpec::Bmode;
            scenario.judge = scenarios::deploy::JudgeSpec::Phantom;
            return scenario.validate();
        }
        if self.arm_addr.is_none() && self.station.is_none() {
            return Ok(());
        }
        let ArmSpec::Realman(spec) = &mut scenario.arm else {
            bail!(
                "--arm-addr / --station: {} runs on the twin ([arm] driver = \"twin\")",
                scenario.origin()
            );
        };
        if let Some(a) = &self.arm_addr {
            spec.addr = a.clone();
        }
        if let Some(s) = &self.station {
            spec.station = Some(s.clone());
        }
        spec.validate()
    }
}

/// The operator at this terminal.
pub(crate) fn terminal() -> SharedConsole {
    Rc::new(RefCell::new(TerminalConsole))
}

/// `sessions/<scenario>-<UTC time>`: a new folder per session.
pub(crate) fn default_session_dir(scenario: &Scenario) -> PathBuf {
    let now = jiff::Timestamp::now()
        .strftime("%Y%m%dT%H%M%SZ")
        .to_string();
    PathBuf::from("sessions").join(format!("{}-{now}", scenario.name))
}

#[derive(clap::Args, Debug)]
pub struct PreflightArgs {
    /// A deployment scenario (`[arm] driver = "realman"`).
    #[arg(long)]
    pub scenario: PathBuf,
    #[command(flatten)]
    pub arm: ArmFlags,
    /// Also write the table as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// `sonotwin preflight`: connect, check, print the table; non-zero on any failure.
pub fn preflight(a: PreflightArgs) -> Result<()> {
    let mut scenario = Scenario::load(&a.scenario)?;
    a.arm.apply(&mut scenario)?;
    let json = OutputPath::check_optional("--json", a.json.as_deref())?;
    let report = scenarios::deploy::preflight_only(&scenario)?;
    println!("{}", report.table());
    if let Some(j) = &json {
        j.write_json(&report)?;
    }
    if !report.passed() {
        bail!("preflight failed: {}", report.failures().join(", "));
    }
    println!("preflight: all {} checks pass", report.rows.len());
    Ok(())
}

#[derive(clap::Args, Debug)]
pub struct LabelArgs {
    /// A session folder recorded with `[judge] kind = "record"`.
    pub session: PathBuf,
}

/// `sonotwin label SESSION`: asks for each recorded stop's verdict and prints the relabelled
/// success table.
pub fn label(a: LabelArgs) -> Result<()> {
    let results = scenarios::deploy::label::label_session(&a.session, &terminal())?;
    println!("{}", scenarios::report::success_table(&results));
    println!(
        "labels: {}\nresults: {}",
        a.session.join("labels.json").display(),
        a.session.join("results-labelled.json").display()
    );
    Ok(())
}
