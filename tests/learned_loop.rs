//! The learned parts end to end, at toy sizes: a dataset generated on the twin trains a VAE, a
//! world model and a policy (both stages) through the same pipeline the CLI uses; the world
//! model is evaluated the paper's way; then a closed-loop trial runs with the learned policy and
//! the world model as the imager, twice, to the same record.

use std::path::Path;

use controllers::episode::NoObserver;
use scenarios::dataset::{generate, GenerateConfig, SubjectChoice};
use scenarios::run::run_trial;
use scenarios::scenario::Scenario;
use scenarios::trial::CampaignContext;
use tch::Device;
use worldmodel::config::{CditConfig, VaeConfig};
use worldmodel::data::{Dataset, Group};
use worldmodel::eval_wm::{evaluate_wm, WmEvalConfig};
use worldmodel::pipeline::{
    new_policy, policy_data, policy_windows, train_vae_on, train_wm_on, OffsetMix, WmStart,
};
use worldmodel::policy::{evaluate, train_stage1, train_stage2, PolicyConfig, PolicyModel};
use worldmodel::train::vae::VaeTrainConfig;
use worldmodel::train::wm::WmTrainConfig;
use worldmodel::world_model::WorldModel;

fn calibration() -> controllers::primitives::ActionCalibration {
    let text = std::fs::read_to_string(scenarios::scenario::default_calibration_path()).unwrap();
    toml::from_str(&text).unwrap()
}

fn tiny_models(dir: &Path) -> (Dataset, std::path::PathBuf, std::path::PathBuf) {
    let data_dir = dir.join("data");
    generate(&GenerateConfig {
        out: data_dir.clone(),
        trajectories_per_group: 2,
        seconds: 30.0,
        frame_rate_hz: 5.0,
        image_px: 32,
        seed: 11,
        subjects: SubjectChoice::Train,
        threads: 2,
        progress: false,
        force: false,
    })
    .expect("dataset");
    let data = Dataset::load(&data_dir).expect("dataset loads");

    let vae_path = dir.join("vae");
    let mut vae_cfg = VaeConfig::tiny();
    vae_cfg.block_out_channels = vec![8, 8, 16, 16];
    let (_, vae_report) = train_vae_on(
        &data,
        &vae_cfg,
        &VaeTrainConfig {
            steps: 3,
            batch_size: 4,
            scale_batches: 1,
            ..VaeTrainConfig::default()
        },
        &vae_path,
        Device::Cpu,
        &mut |_| {},
    )
    .expect("vae trains");
    assert_eq!(vae_report.losses.len(), 3);
    assert!(vae_report.losses.iter().all(|l| l.1.is_finite()));

    let wm_path = dir.join("wm");
    let mut cdit = CditConfig::tiny();
    cdit.hidden = 32;
    cdit.depth = 1;
    cdit.heads = 2;
    let (model, losses) = train_wm_on(
        &data,
        WmStart::Fresh {
            vae: &vae_path,
            cdit,
        },
        &OffsetMix {
            max_offset_s: 10.0,
            ..OffsetMix::default()
        },
        &WmTrainConfig {
            steps: 3,
            batch_size: 4,
            checkpoint_every: 0,
            ..WmTrainConfig::default()
        },
        &wm_path,
        &dir.join("cache"),
        Device::Cpu,
        &mut |_| {},
        &mut |_, _| {},
    )
    .expect("world model trains");
    assert_eq!(losses.len(), 3);
    assert_eq!(model.training.step, 3);
    assert_eq!(model.config.cdit.latent_px, 4);
    // Action scales from the windows: positive, finite, one per dimension.
    assert!(model
        .config
        .action_scales
        .iter()
        .all(|s| s.is_finite() && *s > 0.0));
    (data, vae_path, wm_path)
}

#[test]
fn dataset_to_models_to_a_closed_loop_trial() {
    tch::set_num_threads(1);
    let dir = tempfile::tempdir().unwrap();
    let (data, _vae, wm_path) = tiny_models(dir.path());

    // Resume continues from the saved step.
    let (resumed, _) = train_wm_on(
        &data,
        WmStart::Resume,
        &OffsetMix {
            max_offset_s: 10.0,
            ..OffsetMix::default()
        },
        &WmTrainConfig {
            steps: 5,
            batch_size: 4,
            checkpoint_every: 0,
            ..WmTrainConfig::default()
        },
        &wm_path,
        &dir.path().join("cache"),
        Device::Cpu,
        &mut |_| {},
        &mut |_, _| {},
    )
    .expect("resume");
    assert_eq!(resumed.training.step, 5);

    // Evaluation: every group and horizon present, metrics in range (LPIPS from a weights file
    // in the lpips package's layout; untrained weights, so only the plumbing is under test).
    let wm = WorldModel::load(&wm_path, Device::Cpu).unwrap();
    let lpips_path = dir.path().join("lpips_alex.safetensors");
    worldmodel::lpips::Lpips::untrained(Device::Cpu)
        .save(&lpips_path)
        .unwrap();
    let report = evaluate_wm(
        &wm,
        &data,
        &WmEvalConfig {
            horizons_s: vec![0.4, 2.0],
            windows: 2,
            split: worldmodel::data::Split::Train,
            lpips_weights: Some(lpips_path),
            ..WmEvalConfig::default()
        },
        &mut |_, _| {},
    )
    .expect("eval");
    assert_eq!(report.rows.len(), 6, "{}", report.table());
    for r in &report.rows {
        for q in [
            r.prediction,
            r.prediction_zero_action,
            r.recovery,
            r.recovery_zero_action,
        ] {
            assert!((-1.0..=1.0).contains(&q.ssim), "{}", report.table());
            assert!(q.psnr_db.is_finite() && q.psnr_db > 0.0);
            assert!(q.lpips.is_some_and(f64::is_finite), "{}", report.table());
        }
    }
    assert!(report.table().contains("carotid"));
    assert!(report.table().contains("LPIPS"));
    // The action-awareness measures are there and in range: the corrected recovery where the
    // offset spans the 4-frame context (2 s at 5 Hz; 0.4 s is 2 frames, so none) and the
    // ranking among 8 (mean rank in 1..=8).
    for r in &report.rows {
        if r.horizon_s > 1.0 {
            let c = r.corrected_recovery.expect("corrected recovery");
            assert!((-1.0..=1.0).contains(&c.ssim), "{}", report.table());
            assert!(r.corrected_recovery_zero_action.is_some());
        } else {
            assert!(r.corrected_recovery.is_none(), "{}", report.table());
        }
        let k = r.ranking.expect("ranking");
        assert_eq!((k.windows, k.candidates), (2, 8));
        assert!((0.0..=1.0).contains(&k.top1) && k.top1 <= k.top3, "{k:?}");
        assert!((1.0..=8.0).contains(&k.mean_rank), "{k:?}");
        assert!(r.trajectories >= 1);
    }
    assert!(report.table().contains("Corr - zero"));

    // Policy: stage 1 on the carotid scans, then stage 2 in the world model.
    let pdata = policy_data(
        &data,
        &wm,
        Group::Carotid,
        &dir.path().join("cache"),
        &mut |_, _| {},
    )
    .expect("policy data");
    assert!(pdata.goal_count >= 1);
    let mut cfg = PolicyConfig::tiny();
    cfg.stage1.epochs = 1;
    cfg.stage2.epochs = 1;
    cfg.stage2.rollout_steps = 2;
    let (mut policy, taus) =
        new_policy(&pdata, &data, cfg, calibration(), 4, Device::Cpu).expect("policy builds");
    assert_eq!(taus.len(), pdata.goal_count);
    assert!(policy.bank.tau().iter().all(|t| t.is_finite()));
    let windows = policy_windows(&policy, &pdata.train).expect("windows");
    let before = evaluate(&policy, &windows, 32, false).expect("eval");
    let s1 = train_stage1(&mut policy, &windows, &mut |_| {}).expect("stage 1");
    assert!(s1.epoch_loss.iter().all(|l| l.is_finite()));
    let s2 = train_stage2(&mut policy, &wm, &windows, &mut |_| {}).expect("stage 2");
    assert!(s2.updates > 0);
    let after = evaluate(&policy, &windows, 32, false).expect("eval");
    assert_eq!(before.steps, after.steps);
    let policy_path = dir.path().join("policy");
    policy.save(&policy_path).unwrap();
    PolicyModel::load(&policy_path, Device::Cpu).expect("policy reloads");

    // The closed loop with both learned parts.
    let text = r#"
name = "learned_toy"
task = "carotid"
trials = 1
seed = 5
subjects = "train"
imager = { kind = "world_model", checkpoint = "wm", frame_rate_hz = 5.0, ddim_steps = 2 }

[policy]
kind = "learned"
checkpoint = "policy"
world_model = "wm"

[episode]
max_time_s = 2.0
premature_stop = "ignore"   # an untrained policy stops anywhere; keep the loop running
"#;
    let scenario_path = dir.path().join("learned.toml");
    std::fs::write(&scenario_path, text).unwrap();
    let s = Scenario::load(&scenario_path).expect("scenario");
    let ctx = CampaignContext::new(&s).expect("context");
    let a = run_trial(&ctx, &s, 0, s.seed, &mut NoObserver).expect("trial");
    let b = run_trial(&ctx, &s, 0, s.seed, &mut NoObserver).expect("trial again");
    assert!(a.record.outcome.steps > 10, "{:?}", a.record.outcome);
    assert_eq!(
        serde_json::to_string(&a.record).unwrap(),
        serde_json::to_string(&b.record).unwrap(),
        "same scenario and seed, same trial"
    );
    let wm_stats = ctx.learned.world_model.as_ref().unwrap().server.stats();
    assert!(
        wm_stats
            .predictions
            .load(std::sync::atomic::Ordering::Relaxed)
            > 0,
        "the world model rendered frames"
    );
}

#[test]
fn a_scenario_naming_a_missing_checkpoint_fails_before_any_trial() {
    let dir = tempfile::tempdir().unwrap();
    let text = r#"
name = "bad"
task = "carotid"
seed = 1
[policy]
kind = "learned"
checkpoint = "nope"
world_model = "nope_wm"
"#;
    let p = dir.path().join("bad.toml");
    std::fs::write(&p, text).unwrap();
    let s = Scenario::load(&p).expect("parses");
    let err = match CampaignContext::new(&s) {
        Ok(_) => panic!("a missing checkpoint must fail"),
        Err(e) => format!("{e:#}"),
    };
    assert!(err.contains("policy.checkpoint"), "{err}");
    assert!(err.contains("nope"), "{err}");
}

#[test]
fn shipped_learned_scenarios_load_their_checkpoints_and_run() {
    tch::set_num_threads(1);
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    for name in [
        "carotid_learned.toml",
        "carotid_dagger.toml",
        "thyroid_learned.toml",
        "thyroid_dagger.toml",
        "carotid_wm_imager.toml",
    ] {
        let mut s = Scenario::load(&dir.join(name)).expect("shipped scenario loads");
        s.episode.max_time_s = 2.5;
        let ctx = CampaignContext::new(&s).unwrap_or_else(|e| panic!("{name}: {e:#}"));
        let run = run_trial(&ctx, &s, 0, s.seed, &mut NoObserver)
            .unwrap_or_else(|e| panic!("{name}: {e:#}"));
        assert!(
            run.record.outcome.steps > 0,
            "{name}: {:?}",
            run.record.outcome
        );
    }
}
