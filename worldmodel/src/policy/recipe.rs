//! The whole policy pipeline on a generated dataset, as the integrator runs it, with a
//! stand-in encoder (8 x 8 box average repeated over 4 channels) instead of the VAE. Ignored by
//! default: `SONOTWIN_POLICY_DATA=data/twin30 cargo test -p worldmodel --lib recipe -- --ignored
//! --nocapture` (paths relative to the workspace root).

use std::path::PathBuf;

use controllers::primitives::ActionCalibration;
use tch::{Device, Kind, Tensor};

use super::*;
use crate::data::{Dataset, Group, Split};

fn stand_in_latents(t: &crate::data::Trajectory) -> Tensor {
    let px = t.meta.image_px as i64;
    let n = t.len() as i64;
    let x = Tensor::from_slice(&t.frames)
        .to_kind(Kind::Float)
        .view([n, 1, px, px])
        / 127.5
        - 1.0;
    x.adaptive_avg_pool2d([px / 8, px / 8]).repeat([1, 4, 1, 1])
}

#[test]
#[ignore]
fn twin_dataset_end_to_end() {
    let Ok(rel) = std::env::var("SONOTWIN_POLICY_DATA") else {
        eprintln!("set SONOTWIN_POLICY_DATA to a dataset root");
        return;
    };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    tch::set_num_threads(1);
    let ds = Dataset::load(&root.join(rel)).unwrap();
    let cal_text = std::fs::read_to_string(root.join("scenarios/calibration/neck.toml")).unwrap();
    let cal: ActionCalibration = toml::from_str(&cal_text).unwrap();
    let build = |split: Split| -> Vec<PolicyTrajectory> {
        ds.indices(Some(split), &[Group::Carotid])
            .into_iter()
            .map(|i| {
                let t = &ds.trajectories[i];
                PolicyTrajectory::from_data(t, stand_in_latents(t), 0).unwrap()
            })
            .collect()
    };
    let (train, test) = (build(Split::Train), build(Split::Test));
    let mut cfg = PolicyConfig::tiny();
    cfg.net.latent_px = ds.image_px() / 8;
    cfg.stage1.epochs = 1;
    let mut bank = GoalBank::from_trajectories(&train, 2, 2, cfg.net.goal_samples, 1).unwrap();
    let tau = bank.calibrate_tau(&test, 2, 15).unwrap();
    eprintln!("tau: {tau:?}");
    let data = PolicyDataset::new(&train, &cal, 4, cfg.net.horizon, 1).unwrap();
    let held = PolicyDataset::new(&test, &cal, 4, cfg.net.horizon, 1).unwrap();
    let all = data.batch(&(0..data.len()).collect::<Vec<_>>(), Device::Cpu);
    let hist = all.axis.select(1, 0).bincount(None::<Tensor>, 6);
    let bins = all.bin.select(1, 0).bincount(None::<Tensor>, 5);
    eprintln!(
        "{} train windows, {} test; axis labels {:?}, bins {:?}, stops {}",
        data.len(),
        held.len(),
        Vec::<i64>::try_from(hist).unwrap(),
        Vec::<i64>::try_from(bins).unwrap(),
        all.stop.select(1, 0).sum(Kind::Float).double_value(&[])
    );
    let mut model = PolicyModel::new(cfg, cal, bank, Device::Cpu).unwrap();
    let before = evaluate(&model, &held, 256, true).unwrap();
    let report = train_stage1(&mut model, &data, &mut |_| {}).unwrap();
    let after = evaluate(&model, &held, 256, true).unwrap();
    eprintln!("{report:?}");
    eprintln!("{}", PolicyMetrics::table_header());
    eprintln!("{}", before.table_row("Carotid", "untrained", true));
    eprintln!(
        "{}",
        after.table_row("Carotid", "Supervised only (1 epoch)", true)
    );
}
