//! `poses.csv`: one row per frame, the frame's time stamp and the probe pose in the phantom
//! (patient) frame, optionally the contact wrench on the probe.

use std::fmt::Write as _;
use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::error::DataError;

/// The header without a wrench.
pub const POSE_HEADER: &str = "t_s,x_m,y_m,z_m,qx,qy,qz,qw";
/// The header with the wrench (force in N, torque in N m, probe frame).
pub const POSE_WRENCH_HEADER: &str = "t_s,x_m,y_m,z_m,qx,qy,qz,qw,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm";

/// How far a quaternion's norm may be from 1 (rounded values typed into a CSV); it is
/// normalised on load.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// The parsed columns.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseTable {
    pub times_s: Vec<f64>,
    pub poses: Vec<Isometry3<f64>>,
    pub wrenches: Option<Vec<[f64; 6]>>,
}

/// The CSV text; numbers in Rust's shortest round-trip form, so reading gives the same bits.
pub fn encode(times_s: &[f64], poses: &[Isometry3<f64>], wrenches: Option<&[[f64; 6]]>) -> String {
    let mut out = String::with_capacity(times_s.len() * 160);
    out.push_str(if wrenches.is_some() {
        POSE_WRENCH_HEADER
    } else {
        POSE_HEADER
    });
    out.push('\n');
    for (i, (t, p)) in times_s.iter().zip(poses).enumerate() {
        let v = p.translation.vector;
        let q = p.rotation.quaternion().coords; // [x, y, z, w]
        let _ = write!(
            out,
            "{t},{},{},{},{},{},{},{}",
            v.x, v.y, v.z, q.x, q.y, q.z, q.w
        );
        if let Some(w) = wrenches {
            for x in &w[i] {
                let _ = write!(out, ",{x}");
            }
        }
        out.push('\n');
    }
    out
}

/// Parses `poses.csv` text (`path` names the file in errors).
pub fn decode(path: &Path, text: &str) -> Result<PoseTable, DataError> {
    let line_err = |line: usize, message: String| DataError::Line {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut lines = text.lines().enumerate();
    let header = loop {
        match lines.next() {
            None => return Err(line_err(1, format!("empty file: expected the header `{POSE_HEADER}` (optionally with `,fx_n,fy_n,fz_n,tx_nm,ty_nm,tz_nm`)"))),
            Some((_, l)) if l.trim().is_empty() => continue,
            Some((i, l)) => break (i, l.trim().trim_start_matches('\u{feff}')),
        }
    };
    let names: Vec<&str> = header.1.split(',').map(str::trim).collect();
    let with_wrench = if names.join(",") == POSE_HEADER {
        false
    } else if names.join(",") == POSE_WRENCH_HEADER {
        true
    } else {
        return Err(line_err(
            header.0 + 1,
            format!(
                "header `{}`: expected `{POSE_HEADER}` or `{POSE_WRENCH_HEADER}` (these names, in this order)",
                header.1
            ),
        ));
    };
    let columns = if with_wrench { 14 } else { 8 };
    let mut table = PoseTable {
        times_s: Vec::new(),
        poses: Vec::new(),
        wrenches: with_wrench.then(Vec::new),
    };
    for (i, raw) in lines {
        let line = i + 1;
        let l = raw.trim();
        if l.is_empty() {
            continue;
        }
        let cells: Vec<&str> = l.split(',').map(str::trim).collect();
        if cells.len() != columns {
            return Err(line_err(
                line,
                format!("{} values: expected {columns} (as the header)", cells.len()),
            ));
        }
        let mut v = [0.0f64; 14];
        for (k, c) in cells.iter().enumerate() {
            let x: f64 = c.parse().map_err(|_| {
                line_err(
                    line,
                    format!("column `{}` = {c:?}: expected a number", names[k]),
                )
            })?;
            if !x.is_finite() {
                return Err(line_err(
                    line,
                    format!("column `{}` = {c}: expected a finite number", names[k]),
                ));
            }
            v[k] = x;
        }
        let t = v[0];
        if let Some(prev) = table.times_s.last() {
            if t <= *prev {
                return Err(line_err(
                    line,
                    format!(
                        "t_s = {t}: expected time stamps strictly increasing (previous row {prev})"
                    ),
                ));
            }
        }
        let q = Quaternion::new(v[7], v[4], v[5], v[6]);
        let norm = q.norm();
        if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
            return Err(line_err(
                line,
                format!(
                    "quaternion (qx, qy, qz, qw) has norm {norm:.6}: expected a unit quaternion (within {QUATERNION_NORM_TOLERANCE})"
                ),
            ));
        }
        // Already-unit values (what `encode` writes) are kept bit for bit.
        let rotation = if (norm - 1.0).abs() < 1e-12 {
            UnitQuaternion::new_unchecked(q)
        } else {
            UnitQuaternion::from_quaternion(q)
        };
        table.times_s.push(t);
        table.poses.push(Isometry3::from_parts(
            Translation3::new(v[1], v[2], v[3]),
            rotation,
        ));
        if let Some(w) = table.wrenches.as_mut() {
            w.push([v[8], v[9], v[10], v[11], v[12], v[13]]);
        }
    }
    Ok(table)
}

pub fn read(path: &Path) -> Result<PoseTable, DataError> {
    let text = std::fs::read_to_string(path).map_err(|e| DataError::io(path, e))?;
    decode(path, &text)
}

pub fn write(
    path: &Path,
    times_s: &[f64],
    poses: &[Isometry3<f64>],
    wrenches: Option<&[[f64; 6]]>,
) -> Result<(), DataError> {
    std::fs::write(path, encode(times_s, poses, wrenches)).map_err(|e| DataError::io(path, e))
}
