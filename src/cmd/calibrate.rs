//! `sonotwin calibrate`: fit the action-primitive calibration and save it.

use std::path::PathBuf;

use anyhow::Result;

use scenarios::calibrate::{fit_calibration, SweepConfig};
use scenarios::scenario::Scenario;

#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// Scenario files whose tasks, start distributions and training subjects are swept.
    #[arg(long = "scenario", default_values = ["scenarios/carotid.toml", "scenarios/thyroid.toml"])]
    pub scenarios: Vec<PathBuf>,
    /// Trajectories per scenario.
    #[arg(long, default_value_t = 40)]
    pub trials: u32,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// Where to write the calibration (TOML); stdout when absent.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(a: CalibrateArgs) -> Result<()> {
    let out = crate::output::OutputPath::check_optional("--out", a.out.as_deref())?;
    let scenarios = a
        .scenarios
        .iter()
        .map(|p| Scenario::load(p))
        .collect::<Result<Vec<_>>>()?;
    let cfg = SweepConfig {
        trials: a.trials,
        seed: a.seed,
        ..SweepConfig::default()
    };
    let (cal, n) = fit_calibration(&scenarios, &cfg)?;
    let mut text = format!(
        "# Action-primitive calibration (axes x, y, z in m; rx, ry, rz in rad), per policy step at\n\
         # {:.0} Hz. Fitted by `sonotwin calibrate --trials {} --seed {}` from {} relative motions of\n\
         # sonographer-like sweeps on the training subjects of: {}.\n",
        cfg.rate_hz,
        a.trials,
        a.seed,
        n,
        a.scenarios.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")
    );
    text.push_str(&toml::to_string(&cal)?);
    match &out {
        Some(out) => {
            out.write_bytes(text.as_bytes())?;
            println!(
                "calibration from {n} motions written to {}",
                out.path().display()
            );
        }
        None => print!("{text}"),
    }
    Ok(())
}
