//! `sonotwin render`: one B-mode image of a phantom subject at a probe pose.
//!
//! Poses are `x,y,z,rx,ry,rz`: the probe TCP position in metres and its orientation as a
//! rotation vector in radians (axis times angle), in the phantom frame (default) or in the
//! arm's `base` frame (`--frame base`, with the phantom placed by `--base-from-phantom` or,
//! by default, the scenario default placement). `--goal carotid:1` uses the canonical pose
//! of that goal (numbered 1..=N, as in the paper: carotid 1..=2, thyroid 1..=4; anything else is
//! refused before any work) instead of `--probe-pose`. The image is written as
//! an 8-bit grayscale PNG; a JSON line describing what was rendered goes to stdout.

use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use phantoms::goals::{self, GoalTolerances, Task};
use phantoms::render::{BModeRenderer, GrayImage, ProbeConfig};
use phantoms::{subjects, MotionConfig, Phantom};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PoseFrame {
    Phantom,
    Base,
}

#[derive(clap::Args, Debug)]
pub struct RenderArgs {
    /// Shipped subject name (`sonotwin render --list-subjects`), `nominal`, or a subject file.
    #[arg(long, default_value = "s01")]
    pub subject: String,
    /// Probe TCP pose `x,y,z,rx,ry,rz` (m; rotation vector in rad) in the frame `--frame`.
    #[arg(long, allow_hyphen_values = true, conflicts_with = "goal")]
    pub probe_pose: Option<String>,
    /// Use the canonical pose of a goal instead: `carotid:1`, `carotid:2`, `thyroid:1` .. `thyroid:4`
    /// (numbered from 1).
    #[arg(long)]
    pub goal: Option<String>,
    /// Frame of `--probe-pose`.
    #[arg(long, value_enum, default_value = "phantom")]
    pub frame: PoseFrame,
    /// Phantom placement in base `x,y,z,rx,ry,rz` (m, rad) for `--frame base`; default: the
    /// scenario default placement.
    #[arg(long, allow_hyphen_values = true)]
    pub base_from_phantom: Option<String>,
    /// Output PNG.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Tissue indentation at the face centre (mm), added where the pose itself presses less.
    #[arg(long, default_value_t = 2.0)]
    pub indentation_mm: f64,
    /// Time (s) for physiological motion (only with `--motion`).
    #[arg(long, default_value_t = 0.0)]
    pub time_s: f64,
    /// Motion TOML (the `[disturbances]`-style table: breathing, swallowing, pulsation,
    /// patient_motion); default static.
    #[arg(long)]
    pub motion: Option<PathBuf>,
    /// Probe TOML (`phantoms::render::ProbeConfig` fields, SI units); default: the L11-5 class
    /// probe of facts.md.
    #[arg(long)]
    pub probe: Option<PathBuf>,
    /// Print the shipped subjects with their split and exit.
    #[arg(long)]
    pub list_subjects: bool,
}

fn parse_six(text: &str, what: &str) -> Result<Isometry3<f64>> {
    let v: Vec<f64> = text
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| anyhow!("{what} `{text}`: {e}; expected x,y,z,rx,ry,rz (m, rad)"))?;
    if v.len() != 6 || v.iter().any(|x| !x.is_finite()) {
        bail!(
            "{what} `{text}`: expected 6 finite numbers x,y,z,rx,ry,rz (m, rad), got {}",
            v.len()
        );
    }
    Ok(Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(v[3], v[4], v[5])),
    ))
}

/// `--goal TASK:K` with K numbered from 1 to the task's goal count, as in the paper, the README
/// and `--help`; returns the task and the 0-based goal index.
fn parse_goal(text: &str) -> Result<(Task, usize)> {
    Task::parse_goal(text).map_err(|e| match e {
        phantoms::PhantomError::BadGoalNumber { .. } => anyhow!("{e}"),
        other => anyhow!("--goal `{text}`: {other}"),
    })
}

/// `x,y,z,rx,ry,rz` of a pose (m, rad).
pub fn format_pose(p: &Isometry3<f64>) -> [f64; 6] {
    let t = p.translation.vector;
    let r = p.rotation.scaled_axis();
    [t.x, t.y, t.z, r.x, r.y, r.z]
}

/// The image as an 8-bit greyscale PNG file's bytes.
pub fn encode_png(img: &GrayImage) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let mut enc = png::Encoder::new(&mut bytes, img.width as u32, img.height as u32);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().context("PNG header")?;
    w.write_image_data(&img.pixels).context("PNG data")?;
    w.finish().context("PNG end")?;
    Ok(bytes)
}

pub fn run(a: RenderArgs) -> Result<()> {
    if a.list_subjects {
        for name in subjects::list() {
            let split = subjects::split(&name).map_err(|e| anyhow!("{e}"))?;
            println!("{name}\t{split:?}");
        }
        return Ok(());
    }
    // Every argument is checked before any work (loading the subject, building the phantom).
    let goal_arg = a.goal.as_deref().map(parse_goal).transpose()?;
    let pose_arg = a
        .probe_pose
        .as_deref()
        .map(|t| parse_six(t, "--probe-pose"))
        .transpose()?;
    let out = a
        .out
        .as_deref()
        .ok_or_else(|| anyhow!("--out image.png is required"))?;
    let out = crate::output::OutputPath::check("--out", out)?;
    if !a.indentation_mm.is_finite() || !(-5.0..=20.0).contains(&a.indentation_mm) {
        bail!(
            "--indentation-mm {}: expected a value in [-5, 20] mm",
            a.indentation_mm
        );
    }
    let base_from_phantom = match &a.base_from_phantom {
        Some(t) => parse_six(t, "--base-from-phantom")?,
        None => scenarios::scenario::Placement::default().base_from_phantom(),
    };
    let subject = subjects::load(&a.subject).map_err(|e| anyhow!("{e}"))?;
    let motion = match &a.motion {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("{}: cannot read", p.display()))?;
            MotionConfig::from_toml_str(&text, &p.display().to_string())
                .map_err(|e| anyhow!("{e}"))?
        }
        None => MotionConfig::default(),
    };
    let probe = match &a.probe {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("{}: cannot read", p.display()))?;
            toml::from_str::<ProbeConfig>(&text).map_err(|e| anyhow!("{}: {e}", p.display()))?
        }
        None => ProbeConfig::default(),
    };
    let phantom = Phantom::new(&subject, motion);
    let (pose_phantom, goal) = match (pose_arg, goal_arg) {
        (Some(p), None) => {
            let pose = match a.frame {
                PoseFrame::Phantom => p,
                PoseFrame::Base => base_from_phantom.inverse() * p,
            };
            (pose, None)
        }
        (None, Some((task, k))) => {
            let pose =
                goals::try_target_pose(&phantom, task, k, a.time_s).map_err(|e| anyhow!("{e}"))?;
            (pose, Some((task, k)))
        }
        (None, None) => bail!("give --probe-pose x,y,z,rx,ry,rz or --goal task:k"),
        (Some(_), Some(_)) => bail!("--probe-pose and --goal are exclusive"),
    };
    let indentation_m = a.indentation_mm * 1e-3;
    let mut renderer = BModeRenderer::new(probe).map_err(|e| anyhow!("{e}"))?;
    let img = renderer.render(&phantom, &pose_phantom, indentation_m, a.time_s);
    out.write_bytes(&encode_png(&img)?)?;
    let mut report = serde_json::json!({
        "out": out.path().display().to_string(),
        "subject": subject.name,
        "width": img.width,
        "height": img.height,
        "pose_phantom": format_pose(&pose_phantom),
        "pose_base": format_pose(&(base_from_phantom * pose_phantom)),
        "indentation_mm": a.indentation_mm,
        "time_s": a.time_s,
    });
    if let Some((task, k)) = goal {
        let v = goals::evaluate(
            &phantom,
            task,
            k,
            &pose_phantom,
            indentation_m,
            a.time_s,
            &GoalTolerances::default(),
        );
        report["goal"] = serde_json::json!({
            "task": task.name(),
            "goal": k + 1,
            "name": task.goal_names()[k],
            "reached": v.reached,
            "distance": v.distance,
        });
    }
    println!("{report}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_parsing_rejects_bad_input_with_a_clear_message() {
        let p = parse_six("0.01,0.02,0.03,0,0,1.5707963", "--probe-pose").unwrap();
        assert!((p.translation.vector.y - 0.02).abs() < 1e-12);
        assert!((p.rotation.angle() - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        let e = parse_six("1,2,3", "--probe-pose").unwrap_err().to_string();
        assert!(e.contains("--probe-pose") && e.contains("6"), "{e}");
        let e = parse_six("1,2,x,0,0,0", "--probe-pose")
            .unwrap_err()
            .to_string();
        assert!(e.contains("expected x,y,z,rx,ry,rz"), "{e}");
        let back = format_pose(&p);
        let again = parse_six(&back.map(|v| v.to_string()).join(","), "p").unwrap();
        assert!((again.translation.vector - p.translation.vector).norm() < 1e-12);
    }

    #[test]
    fn goals_are_numbered_from_one_to_the_task_goal_count() {
        assert_eq!(parse_goal("carotid:1").unwrap(), (Task::Carotid, 0));
        assert_eq!(parse_goal("thyroid:4").unwrap(), (Task::Thyroid, 3));
        assert_eq!(parse_goal(" Carotid : 2 ").unwrap(), (Task::Carotid, 1));
        let e = parse_goal("carotid:9").unwrap_err().to_string();
        assert_eq!(e, "goal 9 of carotid: expected 1..=2");
        let e = parse_goal("carotid:0").unwrap_err().to_string();
        assert_eq!(e, "goal 0 of carotid: expected 1..=2");
        let e = parse_goal("thyroid:99999999999999999999")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("not a goal number") && e.contains("1..=4"),
            "{e}"
        );
        let e = parse_goal("carotid:-1").unwrap_err().to_string();
        assert!(
            e.contains("1..=2") && !e.contains("18446744073709551615"),
            "{e}"
        );
        assert!(parse_goal("carotid")
            .unwrap_err()
            .to_string()
            .contains("TASK:K"));
        assert!(parse_goal("knee:1")
            .unwrap_err()
            .to_string()
            .contains("carotid"));
    }
}
