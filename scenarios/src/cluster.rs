//! Batch-system files for a sharded campaign: a Slurm job array with its dependent merge job,
//! and a Kubernetes Indexed Job for clusters without Slurm.
//!
//! Each array task runs one shard (`sonotwin run --shard I/N`), so a task holds many trials:
//! schedulers limit how fast jobs are submitted and started, and a task of one trial would spend
//! more time queued than running. The merge job depends on the array with `afterany`, so it
//! runs even when a task failed, and its log then names the missing shard and the command that
//! reruns it (see [`crate::merge`]).

use std::path::{Path, PathBuf};

use crate::merge::shell_word;

/// Trials per task that `sonotwin slurm` aims for when `--tasks` is not given.
pub const TRIALS_PER_TASK: u32 = 500;

/// Fewer trials per task than this get a note: most of such a task is scheduling overhead.
pub const FEW_TRIALS_PER_TASK: u32 = 100;

/// Slurm's default `MaxArraySize` is 1001 (task ids 0..=1000).
pub const MAX_ARRAY_TASKS: u32 = 1000;

/// Everything the generated files say.
#[derive(Clone, Debug, PartialEq)]
pub struct ArrayJob {
    /// The scenario's name (job names) and seed.
    pub name: String,
    pub seed: u64,
    pub trials: u32,
    pub tasks: u32,
    pub cpus_per_task: u32,
    /// Absolute paths on the cluster's shared file system.
    pub bin: PathBuf,
    pub scenario: PathBuf,
    pub dir: PathBuf,
    /// The scenario as the user named it (relative), for the container's working directory.
    pub scenario_in_image: String,
    pub partition: Option<String>,
    pub time: Option<String>,
    /// Further `#SBATCH` options, each as given (`--qos=short`).
    pub sbatch_args: Vec<String>,
    pub image: String,
}

/// The number of tasks for `trials` when the user gave none: about [`TRIALS_PER_TASK`] each.
pub fn default_tasks(trials: u32) -> u32 {
    trials.div_ceil(TRIALS_PER_TASK).clamp(1, MAX_ARRAY_TASKS)
}

impl ArrayJob {
    fn path(&self, p: &Path) -> String {
        shell_word(&p.display().to_string())
    }

    fn parts_dir(&self) -> PathBuf {
        self.dir.join("parts")
    }

    fn header(&self) -> Vec<String> {
        let mut h = Vec::new();
        if let Some(p) = &self.partition {
            h.push(format!("#SBATCH --partition={p}"));
        }
        if let Some(t) = &self.time {
            h.push(format!("#SBATCH --time={t}"));
        }
        h.extend(self.sbatch_args.iter().map(|a| format!("#SBATCH {a}")));
        h
    }

    /// The job array: task `I` runs shard `I/tasks` into `parts/shard-I.json`.
    pub fn array_sbatch(&self) -> String {
        let per = self.trials.div_ceil(self.tasks);
        let mut s = vec![
            "#!/bin/bash".to_string(),
            format!(
                "# Sonotwin campaign `{}` (seed {}): {} trials as a Slurm job array of {} tasks \
                 (up to {per} trials each).",
                self.name, self.seed, self.trials, self.tasks
            ),
            "# Written by `sonotwin slurm`; submit with ./submit.sh. Task I runs shard I of the"
                .to_string(),
            format!(
                "# {} (its index in the --shard argument, not Slurm's count, so `sbatch \
                 --array=I array.sbatch` reruns one).",
                self.tasks
            ),
            format!("#SBATCH --job-name=sonotwin-{}", self.name),
            format!("#SBATCH --array=0-{}", self.tasks - 1),
            "#SBATCH --ntasks=1".to_string(),
            format!("#SBATCH --cpus-per-task={}", self.cpus_per_task),
            format!(
                "#SBATCH --output={}",
                self.dir.join("logs/shard-%a.out").display()
            ),
        ];
        s.extend(self.header());
        s.push("set -euo pipefail".into());
        s.push(format!(
            "exec {} run {} --trials {} --seed {} --shard \"${{SLURM_ARRAY_TASK_ID}}/{}\" \
             --threads \"${{SLURM_CPUS_PER_TASK:-{}}}\" --quiet --out {}/\"shard-${{SLURM_ARRAY_TASK_ID}}.json\"",
            self.path(&self.bin),
            self.path(&self.scenario),
            self.trials,
            self.seed,
            self.tasks,
            self.cpus_per_task,
            self.path(&self.parts_dir()),
        ));
        s.join("\n") + "\n"
    }

    /// The merge job (submitted with `--dependency=afterany:<array>`).
    pub fn merge_sbatch(&self) -> String {
        let mut s = vec![
            "#!/bin/bash".to_string(),
            format!(
                "# Merges the parts of `{}` (seed {}) into results.json; a missing shard fails \
                 this job with the command that reruns it in logs/merge.out.",
                self.name, self.seed
            ),
            format!("#SBATCH --job-name=sonotwin-{}-merge", self.name),
            "#SBATCH --ntasks=1".to_string(),
            "#SBATCH --cpus-per-task=1".to_string(),
            format!(
                "#SBATCH --output={}",
                self.dir.join("logs/merge.out").display()
            ),
        ];
        s.extend(self.header());
        s.push("set -euo pipefail".into());
        s.push(format!(
            "exec {} merge {} --out {}",
            self.path(&self.bin),
            self.path(&self.parts_dir()),
            self.path(&self.dir.join("results.json"))
        ));
        s.join("\n") + "\n"
    }

    /// Submits the array, then the merge job depending on it; prints both job ids.
    pub fn submit_sh(&self) -> String {
        [
            "#!/bin/bash",
            "# Submits the job array, then the merge job that waits for all of its tasks.",
            "set -euo pipefail",
            "cd \"$(dirname \"$0\")\"",
            "array=$(sbatch --parsable array.sbatch)",
            "array=${array%%;*}",
            "merge=$(sbatch --parsable --dependency=afterany:\"$array\" merge.sbatch)",
            "merge=${merge%%;*}",
            "echo \"array job $array, merge job $merge\"",
            &format!(
                "echo \"watch: squeue -j $array,$merge; results: {}\"",
                self.dir.join("results.json").display()
            ),
        ]
        .join("\n")
            + "\n"
    }

    /// A Kubernetes Indexed Job running the same shards (the task index comes from
    /// `JOB_COMPLETION_INDEX`, the count from `SONOTWIN_SHARD_COUNT`).
    pub fn indexed_job_yaml(&self) -> String {
        let cmd = format!(
            "exec sonotwin run {} --trials {} --seed {} --threads {} --quiet --out \
             /results/parts/shard-$JOB_COMPLETION_INDEX.json",
            shell_word(&self.scenario_in_image),
            self.trials,
            self.seed,
            self.cpus_per_task
        );
        let name = format!("sonotwin-{}-seed{}", self.name, self.seed)
            .to_lowercase()
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
            .collect::<String>();
        format!(
            r#"# The campaign `{name0}` (seed {seed}) as a Kubernetes Indexed Job, for clusters without Slurm: {tasks} pods,
# each running one shard; the index comes from JOB_COMPLETION_INDEX and the count from
# SONOTWIN_SHARD_COUNT. The image must hold `sonotwin` on its PATH and the scenario under
# /sonotwin; the claim `sonotwin-results` collects the parts. When the Job completes, merge:
#   sonotwin merge /results/parts --out /results/results.json
# A failed index: rerun that shard with the command `sonotwin merge` prints.
apiVersion: batch/v1
kind: Job
metadata:
  name: {name}
spec:
  completions: {tasks}
  parallelism: {tasks}
  completionMode: Indexed
  backoffLimit: {tasks}
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: {image}
          workingDir: /sonotwin
          command: ["/bin/sh", "-c", {cmd}]
          env:
            - name: SONOTWIN_SHARD_COUNT
              value: "{tasks}"
          resources:
            requests:
              cpu: "{cpus}"
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: sonotwin-results
"#,
            name0 = self.name,
            seed = self.seed,
            tasks = self.tasks,
            image = self.image,
            cmd = serde_json::to_string(&cmd).unwrap_or_default(),
            cpus = self.cpus_per_task,
        )
    }

    /// The files to write, relative to `dir`, with whether each is executable.
    pub fn files(&self) -> Vec<(&'static str, String, bool)> {
        vec![
            ("array.sbatch", self.array_sbatch(), false),
            ("merge.sbatch", self.merge_sbatch(), false),
            ("submit.sh", self.submit_sh(), true),
            ("indexed-job.yaml", self.indexed_job_yaml(), false),
        ]
    }
}

/// Refuses `#SBATCH` values that would break the script (a newline starts a shell command).
pub fn check_sbatch_value(what: &str, v: &str) -> Result<(), String> {
    if v.is_empty() || v.chars().any(|c| c.is_control()) {
        return Err(format!(
            "{what} {v:?}: expected a non-empty value on one line"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job() -> ArrayJob {
        ArrayJob {
            name: "carotid".into(),
            seed: 2026,
            trials: 200,
            tasks: 4,
            cpus_per_task: 2,
            bin: "/opt/sonotwin/bin/sonotwin".into(),
            scenario: "/home/u/scenarios/carotid.toml".into(),
            dir: "/scratch/u/job one".into(),
            scenario_in_image: "scenarios/carotid.toml".into(),
            partition: Some("short".into()),
            time: Some("01:00:00".into()),
            sbatch_args: vec!["--qos=normal".into()],
            image: "registry/sonotwin:1".into(),
        }
    }

    #[test]
    fn the_array_script_runs_its_shard_with_the_campaign_seed_and_count() {
        let s = job().array_sbatch();
        for line in [
            "#SBATCH --array=0-3",
            "#SBATCH --cpus-per-task=2",
            "#SBATCH --partition=short",
            "#SBATCH --time=01:00:00",
            "#SBATCH --qos=normal",
            "#SBATCH --output=/scratch/u/job one/logs/shard-%a.out",
        ] {
            assert!(s.lines().any(|l| l == line), "{line} not in\n{s}");
        }
        assert!(
            s.contains(
                "exec /opt/sonotwin/bin/sonotwin run /home/u/scenarios/carotid.toml --trials 200 \
                 --seed 2026 --shard \"${SLURM_ARRAY_TASK_ID}/4\""
            ),
            "{s}"
        );
        assert!(
            s.contains("--out '/scratch/u/job one/parts'/\"shard-${SLURM_ARRAY_TASK_ID}.json\""),
            "{s}"
        );
        let m = job().merge_sbatch();
        assert!(
            m.contains("merge '/scratch/u/job one/parts' --out '/scratch/u/job one/results.json'"),
            "{m}"
        );
        assert!(job()
            .submit_sh()
            .contains("--dependency=afterany:\"$array\""));
    }

    #[test]
    fn the_scripts_are_valid_shell() {
        let dir = tempfile::tempdir().unwrap();
        for (name, text, _) in job().files() {
            if name.ends_with(".yaml") {
                continue;
            }
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            let out = std::process::Command::new("bash")
                .arg("-n")
                .arg(&p)
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{name}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }

    #[test]
    fn the_indexed_job_takes_its_count_from_the_environment() {
        let y = job().indexed_job_yaml();
        assert!(y.contains("completions: 4\n") && y.contains("completionMode: Indexed"));
        assert!(y.contains("value: \"4\""), "{y}");
        assert!(y.contains("name: sonotwin-carotid-seed2026"), "{y}");
        assert!(y.contains("shard-$JOB_COMPLETION_INDEX.json"), "{y}");
        assert!(!y.contains("--shard"), "{y}");
    }

    #[test]
    fn tasks_default_to_hundreds_of_trials_each() {
        assert_eq!(default_tasks(1), 1);
        assert_eq!(default_tasks(500), 1);
        assert_eq!(default_tasks(501), 2);
        assert_eq!(default_tasks(100_000), 200);
        assert_eq!(default_tasks(u32::MAX), MAX_ARRAY_TASKS);
        assert!(check_sbatch_value("--time", "1:00:00").is_ok());
        assert!(check_sbatch_value("--time", "1\nrm -rf /").is_err());
        assert!(check_sbatch_value("--partition", "").is_err());
    }
}
