//! The viewer's layout: one tab per trial, and the close-up's camera.

use anyhow::{anyhow, Result};
use nalgebra::Point3;
use rerun::RecordingStream;

use super::config::{trial_root, CampaignLayout, SIM_TIME};

/// One tab per trial. Left: a close-up of the probe on the neck (anatomy, image plane, contact,
/// goal) over the whole arm and the B-mode image; right: forces, goal distance and the logs.
/// Panels start collapsed and the time cursor follows the newest data (the end of a file).
fn layout_blueprint(
    trials: &[u32],
) -> (rerun::blueprint::Blueprint, Vec<(u32, rerun::EntityPath)>) {
    use rerun::blueprint::components::{PanelState, PlayState};
    use rerun::blueprint::{
        Blueprint, BlueprintPanel, ContainerLike, Horizontal, SelectionPanel, Spatial2DView,
        Spatial3DView, Tabs, TextLogView, TimePanel, TimeSeriesView, Vertical,
    };
    let mut closeups = Vec::new();
    let tabs: Vec<ContainerLike> = trials
        .iter()
        .map(|&i| {
            let root = trial_root(i);
            let closeup = Spatial3DView::new(format!("trial {i}: probe on the neck"))
                .with_origin(format!("{root}/world"))
                .with_contents([
                    format!("{root}/world/phantom/**"),
                    format!("{root}/world/probe/**"),
                    format!("{root}/world/contact/**"),
                    format!("{root}/world/goal/**"),
                ]);
            let closeup: ContainerLike = closeup.into();
            if let ContainerLike::View(v) = &closeup {
                closeups.push((i, v.blueprint_path()));
            }
            let arm =
                Spatial3DView::new(format!("trial {i}: arm")).with_origin(format!("{root}/world"));
            let left = Vertical::new([
                closeup,
                Horizontal::new([
                    arm.into(),
                    Spatial2DView::new("B-mode")
                        .with_origin(format!("{root}/image"))
                        .into(),
                ])
                .into(),
            ])
            .with_row_shares([3.0, 2.0]);
            let right = Vertical::new([
                TimeSeriesView::new("contact force (N)")
                    .with_origin(format!("{root}/force/contact"))
                    .into(),
                TimeSeriesView::new("F/T sensor")
                    .with_origin(format!("{root}/force/ft"))
                    .into(),
                TimeSeriesView::new("goal distance (ground truth)")
                    .with_origin(format!("{root}/goal"))
                    .into(),
                TextLogView::new("decisions and safety")
                    .with_origin(format!("{root}/log"))
                    .into(),
            ])
            .with_row_shares([2.0, 2.0, 1.5, 2.5]);
            Horizontal::new([left.into(), right.into()])
                .with_column_shares([3.0, 2.0])
                .with_name(format!("trial {i}"))
                .into()
        })
        .collect();
    let blueprint = Blueprint::new(Tabs::new(tabs))
        .with_auto_views(false)
        .with_blueprint_panel(BlueprintPanel::from_state(PanelState::Collapsed))
        .with_selection_panel(SelectionPanel::from_state(PanelState::Collapsed))
        .with_time_panel(
            TimePanel::new()
                .with_state(PanelState::Collapsed)
                .with_timeline(SIM_TIME)
                .with_play_state(PlayState::Following),
        );
    (blueprint, closeups)
}

/// Sends the layout with view properties the Rust blueprint API does not set (the close-up's
/// eye): the blueprint is captured in memory, the properties are added to the same blueprint
/// store, and the whole is sent before the activation command.
pub(super) fn send_layout(stream: &RecordingStream, layout: &CampaignLayout) -> Result<()> {
    use rerun::external::re_log_types::LogMsg;
    use rerun::external::re_sdk_types::blueprint::archetypes::EyeControls3D;
    let (blueprint, closeups) = layout_blueprint(&layout.trials);
    let (capture, storage) = rerun::RecordingStreamBuilder::new("sonotwin")
        .send_properties(false)
        .memory()?;
    blueprint.send(
        &capture,
        rerun::blueprint::BlueprintActivation {
            make_active: true,
            make_default: true,
        },
    )?;
    capture.flush_blocking()?;
    let mut cmd = None;
    let mut msgs = Vec::new();
    for m in storage.take() {
        match m {
            LogMsg::BlueprintActivationCommand(c) => cmd = Some(c),
            other => msgs.push(other),
        }
    }
    let cmd = cmd.ok_or_else(|| anyhow!("the blueprint API produced no activation command"))?;
    msgs.retain(|m| m.store_id() == &cmd.blueprint_id);
    if let Some(camera) = &layout.camera {
        let (extra, extra_storage) =
            rerun::RecordingStreamBuilder::from_store_id(&cmd.blueprint_id)
                .send_properties(false)
                .memory()?;
        extra.set_time_sequence("blueprint", 0);
        let f = |p: &Point3<f64>| [p.x as f32, p.y as f32, p.z as f32];
        for (_, view) in &closeups {
            extra.log(
                format!("{view}/EyeControls3D"),
                &EyeControls3D::new()
                    .with_position(f(&camera.position))
                    .with_look_target(f(&camera.look_target))
                    .with_eye_up([0.0f32, 0.0, 1.0]),
            )?;
        }
        extra.flush_blocking()?;
        msgs.extend(extra_storage.take().into_iter().filter(|m| {
            m.store_id() == &cmd.blueprint_id && !matches!(m, LogMsg::SetStoreInfo(_))
        }));
    }
    stream.send_blueprint(msgs, cmd);
    Ok(())
}
