//! Files for bulk sensing: pose lists in (CSV with the header `x,y,z,yaw`), scans out (CSV or
//! `.npy`). Errors name the file, the line and the column.

use std::io::Write;
use std::path::Path;

use super::SensorPose;
use crate::csv_io::{self, Shortest, Style, Table};
use crate::error::{Error, Result};
use crate::scene::Scene;

const COLUMNS: [&str; 4] = ["x", "y", "z", "yaw"];

/// Reads sensor poses (x, y, z in m, yaw in rad, scene frame) and checks that each lies inside
/// the tank and outside every obstacle. Blank lines and lines starting with `#` are skipped.
pub fn read_poses_csv(path: &Path, scene: &Scene) -> Result<Vec<SensorPose>> {
    let text = crate::config::read_text(path)?;
    parse_poses_csv(&text, &path.display().to_string(), scene)
}

/// A row of a pose file, its columns in any order.
#[derive(serde::Deserialize)]
struct PoseIn {
    x: f32,
    y: f32,
    z: f32,
    yaw: f32,
}

/// [`read_poses_csv`] on text; `origin` names the source in errors.
pub fn parse_poses_csv(text: &str, origin: &str, scene: &Scene) -> Result<Vec<SensorPose>> {
    let style = Style {
        trim: true,
        comments: true,
    };
    let Some(table) = Table::parse(text, origin, style)? else {
        return Err(Error::Parse {
            origin: origin.into(),
            message: "file is empty: expected the header `x,y,z,yaw` and one pose per line".into(),
        });
    };
    let names = table.header();
    // Checked here rather than by serde, whose messages do not say what the header must be.
    let mut index = [usize::MAX; 4];
    for (col, name) in names.iter().enumerate() {
        match COLUMNS.iter().position(|c| *c == name) {
            Some(k) if index[k] == usize::MAX => index[k] = col,
            Some(_) => {
                return Err(table.header_error(format_args!("column `{name}` appears twice")));
            }
            None => {
                return Err(table.header_error(format_args!(
                    "unknown column `{name}` (the header must be `x,y,z,yaw`)"
                )));
            }
        }
    }
    if let Some(k) = index.iter().position(|i| *i == usize::MAX) {
        return Err(table.header_error(format_args!(
            "missing column `{}` (the header must be `x,y,z,yaw`)",
            COLUMNS[k]
        )));
    }
    let mut poses = Vec::new();
    for row in table.rows() {
        if row.fields().len() != names.len() {
            return Err(row.error(format_args!(
                "{} values, the header has {}",
                row.fields().len(),
                names.len()
            )));
        }
        let p: PoseIn = row.deserialize_by_name()?;
        let v = [p.x, p.y, p.z, p.yaw];
        if let Some(k) = v.iter().position(|v| !v.is_finite()) {
            let raw = &row.fields()[index[k]];
            return Err(row.column_error(index[k], format_args!("{raw} is not finite")));
        }
        poses.push(checked_pose(scene, v).map_err(|m| row.error(m))?);
    }
    if poses.is_empty() {
        return Err(table.error("no poses after the header"));
    }
    Ok(poses)
}

/// A level sensor pose from `[x, y, z, yaw]` (m, m, m, rad), checked to be finite, inside the
/// tank and outside every obstacle; the error says which and where, for the caller to prefix
/// with the pose's origin (a CSV line, an array row).
pub fn checked_pose(scene: &Scene, pose: [f32; 4]) -> std::result::Result<SensorPose, String> {
    if let Some(k) = pose.iter().position(|v| !v.is_finite()) {
        return Err(format!("{} = {} is not finite", COLUMNS[k], pose[k]));
    }
    let [x, y, z, yaw] = pose;
    let (hx, hy, top) = (
        scene.tank.half_x_m(),
        scene.tank.half_y_m(),
        scene.tank.height_m,
    );
    if x.abs() > hx || y.abs() > hy || !(0.0..=top).contains(&z) {
        return Err(format!(
            "pose ({x}, {y}, {z}) m is outside the tank (x in [{}, {hx}], y in [{}, {hy}], z in [0, {top}] m)",
            -hx, -hy
        ));
    }
    if let Some(i) = scene
        .obstacles
        .iter()
        .position(|o| z <= o.height_m(&scene.tank) && o.signed_distance_m([x, y]) <= 0.0)
    {
        return Err(format!("pose ({x}, {y}, {z}) m is inside obstacles[{i}]"));
    }
    Ok(SensorPose::level(x, y, z, yaw))
}

/// One row of a scan file: one range per beam, each written as Rust writes an `f32`.
struct BeamsOut<'a>(&'a [f32]);

impl serde::Serialize for BeamsOut<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.collect_seq(self.0.iter().map(Shortest))
    }
}

/// Writes `rows x cols` values (row-major) as CSV with a header `beam_0, beam_1, ...`;
/// atomically.
pub fn write_rows_csv(path: &Path, values: &[f32], cols: usize) -> Result<()> {
    let header: Vec<String> = (0..cols).map(|b| format!("beam_{b}")).collect();
    csv_io::write_atomically(path, &header, values.chunks(cols.max(1)).map(BeamsOut))
}

/// Writes `rows x cols` little-endian f32 values as a NumPy `.npy` file (format 1.0);
/// atomically.
pub fn write_npy(path: &Path, values: &[f32], rows: usize, cols: usize) -> Result<()> {
    let mut header =
        format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    // Magic (6) + version (2) + length (2) + header + '\n' is padded to a multiple of 64.
    let pad = (64 - (10 + header.len() + 1) % 64) % 64;
    header.push_str(&" ".repeat(pad));
    header.push('\n');
    crate::config::write_atomically(path, |tmp| {
        let mut w = std::io::BufWriter::new(std::fs::File::create(tmp)?);
        w.write_all(b"\x93NUMPY\x01\x00")?;
        w.write_all(&(header.len() as u16).to_le_bytes())?;
        w.write_all(header.as_bytes())?;
        for v in values {
            w.write_all(&v.to_le_bytes())?;
        }
        w.flush()
    })
}
