//! A real Slurm on this machine: the test starts a single-node cluster (munged, slurmctld and
//! slurmd on loopback, from the distribution's slurm-wlm and munge packages, with a minimal
//! slurm.conf it writes itself), has `sonotwin slurm --submit` submit a 4-task job array over a
//! 200-trial campaign with its merge job, waits for the merged results, and asserts that they
//! equal the single-process run's. It stops every daemon it started.
//!
//! Where Slurm is not installed the test says SKIPPED and passes, unless
//! `SONOTWIN_REQUIRE_SLURM=1` (set by `.ci/run`, which installs it), where it fails.

mod cli_support;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use cli_support::{sonotwin, text};
use scenarios::report::{read_results, CampaignResults};

const TRIALS: &str = "200";
const TASKS: &str = "4";

/// The daemons of the test cluster, stopped (jobs cancelled first) when dropped.
struct Cluster {
    dir: PathBuf,
    conf: PathBuf,
    user: String,
    daemons: Vec<(&'static str, Child)>,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new("scancel")
            .args(["-u", &self.user])
            .env("SLURM_CONF", &self.conf)
            .status();
        // slurmd first (it would otherwise re-register), munged last (the others use it).
        for (_, child) in self.daemons.iter_mut().rev() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

impl Cluster {
    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("SLURM_CONF", &self.conf);
        c
    }

    fn log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(name)).unwrap_or_else(|e| format!("({e})"))
    }

    /// What to show when something did not happen in time.
    fn diagnosis(&self) -> String {
        let run = |p: &str, a: &[&str]| {
            self.command(p)
                .args(a)
                .output()
                .map(|o| text(&o.stdout) + &text(&o.stderr))
                .unwrap_or_else(|e| format!("{p}: {e}"))
        };
        format!(
            "sinfo:\n{}\nsqueue:\n{}\nslurmctld.log (tail):\n{}\nslurmd.log (tail):\n{}",
            run("sinfo", &[]),
            run("squeue", &[]),
            tail(&self.log("slurmctld.log"), 30),
            tail(&self.log("slurmd.log"), 30)
        )
    }
}

fn tail(s: &str, n: usize) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

fn found(program: &str) -> bool {
    Command::new("sh")
        .arg("-c")
        .arg(format!("command -v {program}"))
        .stdout(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

fn output_of(program: &str, args: &[&str]) -> String {
    let out = Command::new(program).args(args).output().unwrap();
    text(&out.stdout).trim().to_string()
}

/// A port nothing listens on now (the kernel's pick, released at once).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn spawn(dir: &Path, name: &'static str, program: &str, args: &[&str]) -> (&'static str, Child) {
    let log = std::fs::File::create(dir.join(format!("{name}.stdout"))).unwrap();
    let child = Command::new(program)
        .args(args)
        .env("SLURM_CONF", dir.join("slurm.conf"))
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {program}: {e}"));
    (name, child)
}

fn wait_for(what: &str, limit: Duration, cluster: &Cluster, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        if start.elapsed() > limit {
            panic!(
                "{what}: not within {} s\n{}",
                limit.as_secs(),
                cluster.diagnosis()
            );
        }
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// munged, slurmctld and slurmd in `dir`, the node idle.
fn start_cluster(dir: &Path) -> Cluster {
    let user = output_of("id", &["-un"]);
    let host = output_of("hostname", &["-s"]);
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    for sub in ["state", "spool"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    let mut key = vec![0u8; 1024];
    {
        use std::io::Read;
        std::fs::File::open("/dev/urandom")
            .unwrap()
            .read_exact(&mut key)
            .unwrap();
    }
    let key_file = dir.join("munge.key");
    std::fs::write(&key_file, &key).unwrap();
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    }
    let socket = dir.join("munge.socket");
    let d = |p: &str| dir.join(p).display().to_string();
    let conf = dir.join("slurm.conf");
    std::fs::write(
        &conf,
        format!(
            "# A one-node cluster on loopback for sonotwin's tests.\n\
             ClusterName=sonotwin-test\n\
             SlurmctldHost={host}(127.0.0.1)\n\
             SlurmctldPort={ctld_port}\n\
             SlurmdPort={d_port}\n\
             SlurmUser={user}\n\
             SlurmdUser={user}\n\
             AuthType=auth/munge\n\
             CredType=cred/munge\n\
             AuthInfo=socket={socket}\n\
             StateSaveLocation={state}\n\
             SlurmdSpoolDir={spool}\n\
             SlurmctldPidFile={ctld_pid}\n\
             SlurmdPidFile={d_pid}\n\
             SlurmctldLogFile={ctld_log}\n\
             SlurmdLogFile={d_log}\n\
             ProctrackType=proctrack/linuxproc\n\
             TaskPlugin=task/none\n\
             JobAcctGatherType=jobacct_gather/none\n\
             AccountingStorageType=accounting_storage/none\n\
             SchedulerType=sched/builtin\n\
             SelectType=select/cons_tres\n\
             SelectTypeParameters=CR_CPU\n\
             MpiDefault=none\n\
             ReturnToService=2\n\
             NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} State=UNKNOWN\n\
             PartitionName=test Nodes=ALL Default=YES MaxTime=INFINITE State=UP\n",
            ctld_port = free_port(),
            d_port = free_port(),
            socket = socket.display(),
            state = d("state"),
            spool = d("spool"),
            ctld_pid = d("slurmctld.pid"),
            d_pid = d("slurmd.pid"),
            ctld_log = d("slurmctld.log"),
            d_log = d("slurmd.log"),
        ),
    )
    .unwrap();
    let mut cluster = Cluster {
        dir: dir.to_path_buf(),
        conf: conf.clone(),
        user,
        daemons: Vec::new(),
    };
    let (kf, sock) = (key_file.display().to_string(), socket.display().to_string());
    cluster.daemons.push(spawn(
        dir,
        "munged",
        "munged",
        &[
            "--foreground",
            "--force",
            "--key-file",
            &kf,
            "--socket",
            &sock,
            "--pid-file",
            &d("munged.pid"),
            "--log-file",
            &d("munged.log"),
            "--seed-file",
            &d("munged.seed"),
        ],
    ));
    wait_for("munged's socket", Duration::from_secs(20), &cluster, || {
        socket.exists()
    });
    let conf_s = conf.display().to_string();
    cluster.daemons.push(spawn(
        dir,
        "slurmctld",
        "slurmctld",
        &["-D", "-i", "-f", &conf_s],
    ));
    cluster
        .daemons
        .push(spawn(dir, "slurmd", "slurmd", &["-D", "-f", &conf_s]));
    let c = &cluster;
    wait_for("the node to be idle", Duration::from_secs(60), c, || {
        c.command("sinfo")
            .args(["-h", "-o", "%T"])
            .output()
            .is_ok_and(|o| text(&o.stdout).trim() == "idle")
    });
    cluster
}

fn timeless(mut r: CampaignResults) -> CampaignResults {
    r.wall_time_s = 0.0;
    r
}

#[test]
fn a_job_array_on_a_real_slurm_merges_to_the_single_process_run() {
    let missing: Vec<&str> = ["munged", "slurmctld", "slurmd", "sbatch", "sinfo", "squeue"]
        .into_iter()
        .filter(|p| !found(p))
        .collect();
    if !missing.is_empty() {
        let msg = format!(
            "SKIPPED: Slurm is not installed ({} not found; apt-get install slurm-wlm munge)",
            missing.join(", ")
        );
        if std::env::var("SONOTWIN_REQUIRE_SLURM").as_deref() == Ok("1") {
            panic!("{msg}; SONOTWIN_REQUIRE_SLURM=1: failing instead of skipping");
        }
        eprintln!("{msg}");
        return;
    }
    // A short path: munge's socket name must fit a Unix socket address.
    let dir = tempfile::Builder::new()
        .prefix("sonotwin-slurm")
        .tempdir_in("/tmp")
        .unwrap();
    let cluster = start_cluster(dir.path());
    let job = dir.path().join("job");
    let out = cluster
        .command(env!("CARGO_BIN_EXE_sonotwin"))
        .args([
            "slurm",
            "scenarios/carotid.toml",
            "--trials",
            TRIALS,
            "--tasks",
            TASKS,
            "--dir",
            job.to_str().unwrap(),
            "--submit",
        ])
        .env_remove("RUST_LOG")
        .output()
        .unwrap();
    let said = text(&out.stdout) + &text(&out.stderr);
    assert!(out.status.success(), "sonotwin slurm --submit: {said}");
    assert!(said.contains("submitted: array job"), "{said}");
    // The single-process run meanwhile (the cluster's tasks share these cores).
    let single = dir.path().join("single.json");
    let run = sonotwin(&[
        "run",
        "scenarios/carotid.toml",
        "--trials",
        TRIALS,
        "--quiet",
        "--out",
        single.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    let merged = job.join("results.json");
    wait_for(
        "the merge job's results.json",
        Duration::from_secs(900),
        &cluster,
        || merged.exists(),
    );
    let merge_log = std::fs::read_to_string(job.join("logs/merge.out")).unwrap_or_default();
    assert!(
        merge_log.contains("merged 4 parts of 4 shard(s): 200 trials"),
        "{merge_log}"
    );
    for i in 0..4 {
        let part = read_results(&job.join(format!("parts/shard-{i}.json"))).unwrap();
        let s = part.shard.expect("a part file");
        assert_eq!((s.index, s.count, s.trials_total), (i, 4, 200));
        assert_eq!(part.trials.len(), 50);
    }
    let single = read_results(&single).unwrap();
    let merged = read_results(&merged).unwrap();
    assert_eq!(merged.trials.len(), 200);
    assert_eq!(timeless(merged), timeless(single));
    drop(cluster);
}
