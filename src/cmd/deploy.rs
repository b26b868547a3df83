//! The real arm from the command line: `sonotwin run` of a scenario with `[arm] driver =
//! "realman"` (a recorded session, one trial at a time), `sonotwin preflight` (the checks
//! alone) and `sonotwin label` (verdicts afterwards for a session recorded with
//! `[judge] kind = "record"`).

use std::cell::RefCell;
use std::path::{Path, PathBuf};
use std::rc::Rc;

use anyhow::{bail, Result};
use scenarios::deploy::judges::{SharedConsole, TerminalConsole};
use scenarios::deploy::{DeployOptions, RealmanSpec};
use scenarios::scenario::{ArmSpec, Scenario};

use super::run::{print_results, RunArgs};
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

fn terminal() -> SharedConsole {
    Rc::new(RefCell::new(TerminalConsole))
}

/// `sessions/<scenario>-<UTC time>`: a new folder per session.
fn default_session_dir(scenario: &Scenario) -> PathBuf {
    let now = jiff::Timestamp::now()
        .strftime("%Y%m%dT%H%M%SZ")
        .to_string();
    PathBuf::from("sessions").join(format!("{}-{now}", scenario.name))
}

/// `sonotwin run` of a deployment scenario.
pub fn run_deployment(a: &RunArgs, scenario: &Scenario) -> Result<()> {
    let spec: &RealmanSpec = match &scenario.arm {
        ArmSpec::Realman(s) => s,
        ArmSpec::Twin => bail!("{}: not a deployment scenario", scenario.origin()),
    };
    let refused = [
        (a.baselines || !a.with.is_empty(), "--baselines / --with"),
        (a.shard.is_some(), "--shard"),
        (
            a.threads > 1,
            "--threads (one arm runs one trial at a time)",
        ),
    ];
    if let Some((_, what)) = refused.iter().find(|(on, _)| *on) {
        bail!(
            "{}: [arm] driver = \"realman\" ({}) runs one trial at a time on the arm; {what} does not apply",
            scenario.origin(),
            spec.addr
        );
    }
    let out = OutputPath::check_optional("--out", a.out.as_deref())?;
    OutputPath::check_optional("--record", a.record.as_deref())?;
    if let Some(dir) = &a.report {
        report::check_out_dir(dir)?;
    }
    let mut store = a.store.open(a.out.as_deref())?;
    let session = a
        .session
        .clone()
        .unwrap_or_else(|| default_session_dir(scenario));
    let trials = a.trials.unwrap_or(scenario.trials);
    let seed = a.seed.unwrap_or(scenario.seed);
    let recording = super::run::open_recording(
        a,
        format!("{} on {} (seed {seed})", scenario.name, spec.addr),
        (0..trials).collect(),
    )?;
    let opts = DeployOptions {
        trials,
        seed,
        session: session.clone(),
        console: terminal(),
        recording: recording.as_ref(),
    };
    scenarios::validate::validate_trials("--trials", opts.trials)?;
    eprintln!(
        "deployment: {} trial(s) of {} through the RealMan driver at {}; session {}",
        opts.trials,
        scenario.name,
        spec.addr,
        session.display()
    );
    let outcome = scenarios::deploy::run_session(scenario, &opts)?;
    let results = outcome.results;
    if let Some(rec) = &recording {
        rec.flush()?;
        if let Some(path) = &a.record {
            println!(
                "recording: {} (open with `rerun {}`)",
                path.display(),
                path.display()
            );
        }
    }
    if !outcome.preflight_passed {
        bail!(
            "preflight failed ({}); nothing moved. The table above names each failing row; `sonotwin preflight --scenario {}` checks again",
            results
                .deployment
                .as_ref()
                .map(|d| d.preflight.failures().join(", "))
                .unwrap_or_default(),
            scenario.source.as_deref().unwrap_or(Path::new("F")).display()
        );
    }
    print_results(&results);
    println!("session: {}", session.display());
    if let Some(out) = &out {
        out.write_json(&results)?;
        println!("results: {}", out.path().display());
    }
    let store_id = match &mut store {
        Some(store) => Some(store.append(&results, Some(scenario), a.out.as_deref())?),
        None => None,
    };
    if let Some(dir) = &a.report {
        let run =
            super::report::this_build(scenario.name.clone(), &results, a.out.as_deref(), store_id);
        super::report::write(
            vec![run],
            &super::report::store_of(store.as_ref()),
            Vec::new(),
            dir,
        )?;
    }
    if let Some(p) = &results.partial {
        bail!(
            "session ended early: {} ({} of {} trials finished; the tables, {} and any --out file hold those, marked \"partial\")",
            p.reason,
            p.trials_finished,
            p.trials_requested,
            session.join("results.json").display()
        );
    }
    Ok(())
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
