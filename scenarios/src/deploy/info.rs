//! What a deployment run says about itself in its results file: the session, the controller,
//! who judged, and the preflight table. Plain data (the results format holds it), so it sits
//! below everything that runs a session.

use serde::{Deserialize, Serialize};

/// What a deployment run was, in its results file (`deployment`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DeploymentInfo {
    pub driver: String,
    pub addr: String,
    /// The controller's software (`Product_version`), as preflight read it.
    pub controller_version: String,
    /// Who judged the goals: `served` (the served twin), `operator`, `record` (the policy's
    /// word, to be labelled with `sonotwin label`).
    pub judge: String,
    pub imager: String,
    /// The recorded session's folder.
    pub session: String,
    pub preflight: PreflightReport,
    /// Faults and operator decisions that ended or changed the session, in order.
    #[serde(default)]
    pub notes: Vec<String>,
}

/// One check.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PreflightRow {
    /// What was checked (`controller version`, `tool frame`, ...): the row a failure names.
    pub check: String,
    pub passed: bool,
    pub measured: String,
    pub expected: String,
}

/// Every check, in the order they ran.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PreflightReport {
    pub controller_version: String,
    pub rows: Vec<PreflightRow>,
}

impl PreflightReport {
    pub fn passed(&self) -> bool {
        self.rows.iter().all(|r| r.passed)
    }

    /// The names of the rows that failed.
    pub fn failures(&self) -> Vec<&str> {
        self.rows
            .iter()
            .filter(|r| !r.passed)
            .map(|r| r.check.as_str())
            .collect()
    }

    /// The table for people.
    pub fn table(&self) -> String {
        let w = self
            .rows
            .iter()
            .map(|r| r.check.len())
            .max()
            .unwrap_or(5)
            .max(5);
        let m = self
            .rows
            .iter()
            .map(|r| r.measured.len())
            .max()
            .unwrap_or(8)
            .max(8);
        let mut s = format!("{:<w$}  {:<4}  {:<m$}  expected\n", "check", "", "measured");
        for r in &self.rows {
            s += &format!(
                "{:<w$}  {:<4}  {:<m$}  {}\n",
                r.check,
                if r.passed { "ok" } else { "FAIL" },
                r.measured,
                r.expected
            );
        }
        s
    }

    pub(super) fn row(&mut self, check: &str, passed: bool, measured: String, expected: String) {
        self.rows.push(PreflightRow {
            check: check.into(),
            passed,
            measured,
            expected,
        });
    }

    /// A check that could not be made counts as failed, with the reason as its measurement.
    pub(super) fn unmeasured(
        &mut self,
        check: &str,
        error: impl std::fmt::Display,
        expected: String,
    ) {
        self.row(check, false, format!("error: {error}"), expected);
    }
}
