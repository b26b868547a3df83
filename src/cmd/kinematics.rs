//! `sonotwin fk` / `sonotwin ik`: the arm's kinematics on the command line.
//!
//! `fk` reads joint sets in degrees (one comma-separated line each, from stdin or `--deg`) and
//! prints one JSON object per line:
//! `{"position_m":[x,y,z],"rotation_matrix":[[r00,r01,r02],[r10,r11,r12],[r20,r21,r22]]}`
//! (base frame, row-major). A joint outside the URDF's position limits is bad input: the arm
//! cannot be there, so a pose for it would be a pose the arm never reaches.
//!
//! `ik` reads poses, either `x,y,z,rx,ry,rz` (metres and a rotation vector in radians, base frame)
//! or the JSON objects `fk` prints (so `sonotwin fk | sonotwin ik` round-trips), and prints
//! `{"joints_deg":[...],"position_error_m":e,"rotation_error_rad":r}` per pose. A pose it cannot
//! reach prints `{"unreachable":true,"position_residual_m":..,"rotation_residual_rad":..,
//! "closest_joints_deg":[...]}`. Each pose is seeded with the previous solution (the first with
//! `--seed-deg`, default the neck home; a seed outside the joint limits is refused, not clamped),
//! so a stream of nearby poses stays on one configuration branch. Positions beyond
//! [`MAX_POSITION_M`] and rotation vectors longer than a full turn are refused as bad input (a
//! unit mistake, or numbers whose arithmetic overflows), not answered "unreachable".
//!
//! Streams never stop at a bad line: blank lines and lines starting with `#` are skipped, and
//! every other line gets exactly one output line, so outputs stay aligned with inputs. A line that
//! cannot be used prints `{"line":N,"error":"..."}` in its place (also on stderr) and the stream
//! goes on; an `fk` error line piped into `ik` comes out as an error line again. After the last
//! line the command exits non-zero if any line was bad (or, for `ik`, unreachable), saying how
//! many on stderr. A bad `--deg`, `--pose` or `--seed-deg` is a plain error before any output.

use std::io::{BufRead, Write};
use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use robot_models::{FrameId, IkError, IkOptions, KinematicModel, RM65B_NECK_HOME_DEG};
use serde_json::json;

#[derive(clap::Args)]
pub struct FkArgs {
    /// Frame to report: flange (the vendor's end frame), sensor (F/T measuring frame) or probe (TCP).
    #[arg(long, default_value = "probe")]
    pub frame: String,
    /// One joint set in degrees, `a,b,c,d,e,f`; without it, joint sets are read from stdin.
    #[arg(long, allow_hyphen_values = true)]
    pub deg: Option<String>,
    /// A URDF other than the shipped RM65-B (must define flange, sensor and probe links).
    #[arg(long)]
    pub urdf: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct IkArgs {
    /// Frame the poses are for: flange, sensor or probe (TCP).
    #[arg(long, default_value = "probe")]
    pub frame: String,
    /// One pose `x,y,z,rx,ry,rz` (m; rotation vector in rad, base frame); without it, poses are
    /// read from stdin (that format or fk's JSON lines).
    #[arg(long, allow_hyphen_values = true)]
    pub pose: Option<String>,
    /// Seed joint set in degrees for the first pose (default: the neck home configuration).
    #[arg(long, allow_hyphen_values = true)]
    pub seed_deg: Option<String>,
    /// Seed every pose with `--seed-deg` instead of the previous solution.
    #[arg(long)]
    pub fixed_seed: bool,
    /// A URDF other than the shipped RM65-B.
    #[arg(long)]
    pub urdf: Option<PathBuf>,
}

fn load_model(urdf: &Option<PathBuf>) -> Result<KinematicModel> {
    match urdf {
        Some(p) => {
            KinematicModel::from_urdf_file(p).with_context(|| format!("loading {}", p.display()))
        }
        None => KinematicModel::rm65b().context("loading the shipped RM65-B URDF"),
    }
}

fn parse_frame(s: &str) -> Result<FrameId> {
    s.parse::<FrameId>().map_err(|e| anyhow!("--frame: {e}"))
}

/// `n` comma-separated finite numbers.
fn parse_numbers<const N: usize>(s: &str, what: &str) -> Result<[f64; N]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        bail!(
            "expected {N} comma-separated {what}, got {} field(s) in `{s}`",
            parts.len()
        );
    }
    let mut out = [0.0; N];
    for (i, p) in parts.iter().enumerate() {
        let v: f64 = p
            .parse()
            .map_err(|_| anyhow!("field {} (`{p}`) is not a number; expected {what}", i + 1))?;
        if !v.is_finite() {
            bail!("field {} (`{p}`) is not finite", i + 1);
        }
        out[i] = v;
    }
    Ok(out)
}

fn pose_json(p: &Isometry3<f64>) -> serde_json::Value {
    let t = p.translation.vector;
    let r = p.rotation.to_rotation_matrix();
    let m = r.matrix();
    json!({
        "position_m": [t.x, t.y, t.z],
        "rotation_matrix": [
            [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
            [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
            [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
        ],
    })
}

/// Largest position component `ik` accepts, metres. The RM65-B reaches 0.61 m; 10 m leaves room
/// for other URDFs while refusing millimetres typed as metres and values (like 1e308) whose
/// residuals overflow to NaN, which would print as an "unreachable" answer with a null residual.
pub const MAX_POSITION_M: f64 = 10.0;

/// Slack on the joint limits, radians: a joint typed exactly at its limit in degrees must pass
/// even where the degree-to-radian conversion lands one ulp outside the URDF's value.
const LIMIT_SLACK_RAD: f64 = 1e-9;

/// Degrees for messages: at most 6 decimals, no trailing zeros (`178`, not `178.000000`).
fn deg_text(rad: f64) -> String {
    let d = (rad.to_degrees() * 1e6).round() / 1e6;
    format!("{d}")
}

/// Refuses a joint set outside the model's position limits, naming the first joint that is.
///
/// Why: `fk` of such a set is a pose the arm can never take, and IK would clamp such a seed
/// silently and answer for another seed than the one asked for.
fn check_joint_limits(model: &KinematicModel, q_rad: &[f64; 6]) -> Result<()> {
    let names = model.joint_names();
    for (k, (lim, &q)) in model.joint_limits().iter().zip(q_rad).enumerate() {
        if q < lim.lower_rad - LIMIT_SLACK_RAD || q > lim.upper_rad + LIMIT_SLACK_RAD {
            let name = if names[k] == format!("joint{}", k + 1) {
                String::new()
            } else {
                format!(" (`{}`)", names[k])
            };
            bail!(
                "joint {}{name} = {}° is outside its limits [{}°, {}°] (URDF of {})",
                k + 1,
                deg_text(q),
                deg_text(lim.lower_rad),
                deg_text(lim.upper_rad),
                model.name()
            );
        }
    }
    Ok(())
}

/// Six joint angles in degrees, within the model's limits, as radians.
fn parse_joints_deg(model: &KinematicModel, text: &str, what: &str) -> Result<[f64; 6]> {
    let q = parse_numbers::<6>(text, what)?.map(f64::to_radians);
    check_joint_limits(model, &q)?;
    Ok(q)
}

/// What one stream line gave: an answer to print, or an answer that also counts as a failure
/// (an unreachable pose: valid input, no solution).
enum Answer {
    Ok(serde_json::Value),
    Failed(serde_json::Value),
}

/// Counts of a finished stream.
#[derive(Debug, Default, PartialEq)]
struct StreamTally {
    lines: usize,
    bad: Vec<usize>,
    failed: usize,
}

impl StreamTally {
    /// The error a finished stream exits with, if any line was bad or failed.
    fn into_result(self, failed_what: &str) -> Result<()> {
        let mut parts = Vec::new();
        if !self.bad.is_empty() {
            let shown: Vec<String> = self.bad.iter().take(10).map(|n| n.to_string()).collect();
            let more = if self.bad.len() > 10 { ", ..." } else { "" };
            parts.push(format!(
                "{} of {} input line(s) were bad (line {}{more})",
                self.bad.len(),
                self.lines,
                shown.join(", ")
            ));
        }
        if self.failed > 0 {
            parts.push(format!("{} of {} {failed_what}", self.failed, self.lines));
        }
        if parts.is_empty() {
            Ok(())
        } else {
            bail!("{}", parts.join("; "))
        }
    }
}

/// The error line printed in place of a bad input line (the stream's JSON-lines format).
fn error_line(n: usize, e: &anyhow::Error) -> serde_json::Value {
    json!({"line": n, "error": format!("{e:#}")})
}

/// Runs `f` on every non-blank, non-comment line of `input` (line numbers from 1, counting every
/// line) and prints one JSON line per input line: `f`'s answer, or an error line when `f` refuses
/// the line. Only reading the input and writing the output stop the stream.
fn run_stream(
    input: impl BufRead,
    out: &mut impl Write,
    mut f: impl FnMut(usize, &str) -> Result<Answer>,
) -> Result<StreamTally> {
    let mut tally = StreamTally::default();
    for (i, line) in input.split(b'\n').enumerate() {
        let n = i + 1;
        let bytes = line.with_context(|| format!("reading input line {n}"))?;
        let answer = match std::str::from_utf8(&bytes) {
            Ok(text) => {
                let t = text.trim();
                if t.is_empty() || t.starts_with('#') {
                    continue;
                }
                f(n, t)
            }
            Err(e) => Err(anyhow!("not UTF-8 text ({e})")),
        };
        tally.lines += 1;
        let value = match answer {
            Ok(Answer::Ok(v)) => v,
            Ok(Answer::Failed(v)) => {
                tally.failed += 1;
                v
            }
            Err(e) => {
                eprintln!("line {n}: {e:#}");
                tally.bad.push(n);
                error_line(n, &e)
            }
        };
        writeln!(out, "{value}").context("writing the output")?;
    }
    out.flush().context("writing the output")?;
    Ok(tally)
}

pub fn fk(a: FkArgs) -> Result<()> {
    let model = load_model(&a.urdf)?;
    let frame = parse_frame(&a.frame)?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let angles = "joint angles in degrees";
    if let Some(d) = &a.deg {
        let q = parse_joints_deg(&model, d, angles).context("--deg")?;
        writeln!(out, "{}", pose_json(&model.fk(&q, frame)))?;
        return Ok(());
    }
    let tally = run_stream(std::io::stdin().lock(), &mut out, |_, text| {
        let q = parse_joints_deg(&model, text, angles)?;
        Ok(Answer::Ok(pose_json(&model.fk(&q, frame))))
    })?;
    tally.into_result("")
}

/// Refuses an error line of an upstream `fk`/`ik` stream (`{"line":N,"error":..}`), passing its
/// message on, so `fk | ik` reports the line that went wrong instead of "missing position_m".
fn upstream_error(text: &str) -> Result<()> {
    if !text.starts_with('{') {
        return Ok(());
    }
    let Ok(v) = serde_json::from_str::<serde_json::Value>(text) else {
        return Ok(());
    };
    if let Some(e) = v.get("error") {
        let msg = e
            .as_str()
            .map(str::to_string)
            .unwrap_or_else(|| e.to_string());
        match v.get("line") {
            Some(l) => bail!("the upstream stream's line {l} was bad: {msg}"),
            None => bail!("the upstream stream reported an error: {msg}"),
        }
    }
    Ok(())
}

/// Refuses positions no arm reaches (see [`MAX_POSITION_M`]).
fn check_position(p: &Vector3<f64>) -> Result<()> {
    for (axis, v) in ["x", "y", "z"].iter().zip(p.iter()) {
        if !v.is_finite() || v.abs() > MAX_POSITION_M {
            // `1e308`, not 309 digits.
            let v = if v.abs() >= 1e6 {
                format!("{v:e}")
            } else {
                format!("{v}")
            };
            bail!(
                "position {axis} = {v} m is outside ±{MAX_POSITION_M} m (positions are in metres; \
                 the RM65-B reaches 0.61 m)"
            );
        }
    }
    Ok(())
}

/// A pose from `x,y,z,rx,ry,rz` or from fk's JSON object.
fn parse_pose(text: &str) -> Result<Isometry3<f64>> {
    if text.starts_with('{') {
        let v: serde_json::Value = serde_json::from_str(text).context("not valid JSON")?;
        let p: [f64; 3] = serde_json::from_value(
            v.get("position_m")
                .cloned()
                .ok_or_else(|| anyhow!("missing `position_m`"))?,
        )
        .context("`position_m` must be [x, y, z] in metres")?;
        check_position(&Vector3::from(p))?;
        let r: [[f64; 3]; 3] = serde_json::from_value(
            v.get("rotation_matrix")
                .cloned()
                .ok_or_else(|| anyhow!("missing `rotation_matrix`"))?,
        )
        .context("`rotation_matrix` must be 3 rows of 3 numbers")?;
        let m = Matrix3::from_fn(|i, j| r[i][j]);
        let orth = (m.transpose() * m - Matrix3::identity()).amax();
        if !(orth < 1e-6 && (m.determinant() - 1.0).abs() < 1e-6) {
            bail!(
                "`rotation_matrix` is not a rotation (|R^T R - I| = {orth:.2e}, det = {:.6})",
                m.determinant()
            );
        }
        let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
        return Ok(Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            rot,
        ));
    }
    let v = parse_numbers::<6>(text, "pose values x,y,z (m), rx,ry,rz (rad)")?;
    check_position(&Vector3::new(v[0], v[1], v[2]))?;
    let r = Vector3::new(v[3], v[4], v[5]);
    // A rotation vector longer than a full turn is almost always degrees given as radians (and
    // its norm may overflow); every orientation has one of length <= pi.
    let angle = r.norm();
    if !angle.is_finite() || angle > std::f64::consts::TAU * (1.0 + 1e-9) {
        bail!(
            "rotation vector rx,ry,rz has length {angle} rad, more than a full turn (2π); \
             it is axis times angle in radians"
        );
    }
    Ok(Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_scaled_axis(r),
    ))
}

/// The answer to one IK query (input line `n`): the solution (and the next seed) or the
/// unreachable report, also on stderr.
fn ik_answer(
    n: usize,
    model: &KinematicModel,
    target: &Isometry3<f64>,
    frame: FrameId,
    seed: &[f64; 6],
    opts: &IkOptions,
) -> Result<(Answer, Option<[f64; 6]>)> {
    match model.ik(target, frame, seed, opts) {
        Ok(sol) => Ok((
            Answer::Ok(json!({
                "joints_deg": sol.q_rad.map(f64::to_degrees),
                "position_error_m": sol.position_error_m,
                "rotation_error_rad": sol.rotation_error_rad,
            })),
            Some(sol.q_rad),
        )),
        Err(IkError::Unreachable {
            position_residual_m,
            rotation_residual_rad,
            best_q_rad,
            ..
        }) => {
            // Residuals that are not finite mean the query itself was unusable, not that the arm
            // falls short of it: say so instead of printing `null` residuals.
            if !(position_residual_m.is_finite() && rotation_residual_rad.is_finite()) {
                bail!("the pose gives a non-finite IK residual; it is not a usable target");
            }
            eprintln!(
                "line {n}: unreachable: residual {position_residual_m:.6} m, \
                 {rotation_residual_rad:.6} rad"
            );
            Ok((
                Answer::Failed(json!({
                    "unreachable": true,
                    "position_residual_m": position_residual_m,
                    "rotation_residual_rad": rotation_residual_rad,
                    "closest_joints_deg": best_q_rad.map(f64::to_degrees),
                })),
                None,
            ))
        }
        Err(e) => Err(anyhow!("{e}")),
    }
}

pub fn ik(a: IkArgs) -> Result<()> {
    let model = load_model(&a.urdf)?;
    let frame = parse_frame(&a.frame)?;
    let first_seed = match &a.seed_deg {
        Some(s) => {
            parse_joints_deg(&model, s, "seed joint angles in degrees").context("--seed-deg")?
        }
        None => RM65B_NECK_HOME_DEG.map(f64::to_radians),
    };
    let opts = IkOptions::default();
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let mut seed = first_seed;
    let mut solve = |n: usize, target: &Isometry3<f64>| -> Result<Answer> {
        let (answer, solution) = ik_answer(n, &model, target, frame, &seed, &opts)?;
        if let (Some(q), false) = (solution, a.fixed_seed) {
            seed = q;
        }
        Ok(answer)
    };
    let tally = match &a.pose {
        Some(p) => {
            let target = parse_pose(p).context("--pose")?;
            let answer = solve(1, &target)?;
            let (value, failed) = match answer {
                Answer::Ok(v) => (v, 0),
                Answer::Failed(v) => (v, 1),
            };
            writeln!(out, "{value}")?;
            StreamTally {
                lines: 1,
                bad: Vec::new(),
                failed,
            }
        }
        None => run_stream(std::io::stdin().lock(), &mut out, |n, text| {
            upstream_error(text)?;
            let target = parse_pose(text)?;
            solve(n, &target)
        })?,
    };
    tally.into_result("pose(s) unreachable")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_parse_and_errors_name_the_field() {
        assert_eq!(
            parse_numbers::<3>(" 1, -2.5 ,3e-1", "x").unwrap(),
            [1.0, -2.5, 0.3]
        );
        let e = parse_numbers::<6>("1,2,3", "joint angles")
            .unwrap_err()
            .to_string();
        assert!(e.contains("expected 6") && e.contains("got 3"), "{e}");
        let e = parse_numbers::<2>("1,abc", "v").unwrap_err().to_string();
        assert!(e.contains("field 2") && e.contains("abc"), "{e}");
        assert!(parse_numbers::<1>("inf", "v").is_err());
    }

    #[test]
    fn fk_json_parses_back_as_the_same_pose() {
        let m = KinematicModel::rm65b().unwrap();
        let q = RM65B_NECK_HOME_DEG.map(f64::to_radians);
        let p = m.fk(&q, FrameId::Probe);
        let back = parse_pose(&pose_json(&p).to_string()).unwrap();
        assert!((back.translation.vector - p.translation.vector).norm() < 1e-15);
        assert!(back.rotation.angle_to(&p.rotation) < 1e-12);
        // The CSV form: position and rotation vector.
        let r = p.rotation.scaled_axis();
        let t = p.translation.vector;
        let csv = format!("{},{},{},{},{},{}", t.x, t.y, t.z, r.x, r.y, r.z);
        let back = parse_pose(&csv).unwrap();
        assert!(back.rotation.angle_to(&p.rotation) < 1e-12);
    }

    #[test]
    fn bad_rotation_matrix_is_refused() {
        let e = parse_pose(r#"{"position_m":[0,0,0],"rotation_matrix":[[1,0,0],[0,1,0],[0,0,2]]}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a rotation"), "{e}");
        let e = parse_pose(r#"{"position_m":[0,0]}"#).unwrap_err();
        assert!(format!("{e:#}").contains("position_m"), "{e:#}");
    }

    #[test]
    fn joints_outside_the_urdf_limits_are_refused_naming_joint_value_and_limit() {
        let m = KinematicModel::rm65b().unwrap();
        let e = parse_joints_deg(&m, "400,0,0,0,0,0", "j")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("joint 1") && e.contains("400°") && e.contains("[-178°, 178°]"),
            "{e}"
        );
        let e = parse_joints_deg(&m, "0,0,0,0,-129,0", "j")
            .unwrap_err()
            .to_string();
        assert!(e.contains("joint 5") && e.contains("128°"), "{e}");
        // Exactly at the limits is inside them.
        parse_joints_deg(&m, "178,-130,135,-178,128,360", "j").unwrap();
    }

    #[test]
    fn absurd_poses_are_bad_input() {
        let e = parse_pose("1e308,0,0,0,0,0").unwrap_err().to_string();
        assert!(e.contains("position x") && e.contains("metres"), "{e}");
        let e = parse_pose("0.3,0,0.4,180,0,0").unwrap_err().to_string();
        assert!(e.contains("full turn"), "{e}");
        let e =
            parse_pose(r#"{"position_m":[0,0,1e300],"rotation_matrix":[[1,0,0],[0,1,0],[0,0,1]]}"#)
                .unwrap_err()
                .to_string();
        assert!(e.contains("position z"), "{e}");
        parse_pose("0.3,0,0.4,0,3.14159,0").unwrap();
    }

    #[test]
    fn a_stream_reports_each_bad_line_in_place_and_goes_on() {
        let input: &[u8] = b"1\n\n# comment\nbad\n\xff\n2\n";
        let mut out = Vec::new();
        let tally = run_stream(input, &mut out, |_, t| {
            let v: f64 = t.parse().map_err(|_| anyhow!("`{t}` is not a number"))?;
            Ok(Answer::Ok(json!({ "v": v })))
        })
        .unwrap();
        let lines: Vec<serde_json::Value> = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 4, "{lines:?}");
        assert_eq!(lines[0], json!({"v": 1.0}));
        assert_eq!(lines[1]["line"], 4);
        assert!(lines[1]["error"].as_str().unwrap().contains("bad"));
        assert_eq!(lines[2]["line"], 5);
        assert!(lines[2]["error"].as_str().unwrap().contains("UTF-8"));
        assert_eq!(lines[3], json!({"v": 2.0}));
        assert_eq!(tally.bad, vec![4, 5]);
        let e = tally.into_result("x").unwrap_err().to_string();
        assert!(
            e.contains("2 of 4 input line(s) were bad (line 4, 5)"),
            "{e}"
        );
    }

    #[test]
    fn an_upstream_error_line_is_passed_on() {
        let e = upstream_error(r#"{"line":3,"error":"joint 1 = 400°"}"#).unwrap_err();
        assert!(e.to_string().contains("line 3") && e.to_string().contains("400°"));
        upstream_error(r#"{"position_m":[0,0,0]}"#).unwrap();
        upstream_error("0,0,0,0,0,0").unwrap();
    }
}
