//! carina's own tracking CSV, documented so that any script can write it:
//!
//! ```text
//! tool,dof,time_s,status,x_mm,y_mm,z_mm,qw,qx,qy,qz,error_mm
//! tip,5,0.000,valid,12.5,-40.25,-210,0.7071,0,0.7071,0,0.31
//! tip,5,0.025,missing,,,,,,,,
//! ```
//!
//! One row per sample; `dof` is 5 or 6; `status` is `valid` or `missing`; positions in millimetres in the
//! tracker's frame; the quaternion (w, x, y, z) rotates tool to tracker; `error_mm` may be empty.

use nalgebra::Vector3;

use super::tracking_log::rotation_from_quaternion;
use super::{Dof, Sample, SampleStatus, Tool, TrackingLog};
use crate::FormatError;

pub const HEADER: &str = "tool,dof,time_s,status,x_mm,y_mm,z_mm,qw,qx,qy,qz,error_mm";

pub fn write_plain_csv(log: &TrackingLog) -> String {
    let mut out = format!("{HEADER}\n");
    for tool in &log.tools {
        let name = tool.name.replace([',', '\n', '\r'], " ");
        for s in &tool.samples {
            if s.is_valid() {
                let q = s.rotation.quaternion();
                let error = s.error.map(|e| e.to_string()).unwrap_or_default();
                out.push_str(&format!(
                    "{name},{},{},valid,{},{},{},{},{},{},{},{error}\n",
                    tool.dof.count(),
                    s.time,
                    s.position.x,
                    s.position.y,
                    s.position.z,
                    q.w,
                    q.i,
                    q.j,
                    q.k
                ));
            } else {
                out.push_str(&format!(
                    "{name},{},{},missing,,,,,,,,\n",
                    tool.dof.count(),
                    s.time
                ));
            }
        }
    }
    out
}

pub fn read_plain_csv(file: &str, text: &str) -> Result<TrackingLog, FormatError> {
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    match lines.next() {
        Some((_, h)) if h.trim() == HEADER => {}
        _ => {
            return Err(FormatError::new(
                file,
                format!("the first line must be {HEADER}"),
            ))
        }
    }
    let mut tools: Vec<Tool> = Vec::new();
    for (n, line) in lines {
        let row = n + 1;
        let c: Vec<&str> = line.split(',').map(str::trim).collect();
        if c.len() != 12 {
            return Err(FormatError::new(
                file,
                format!("line {row} has {} columns, not 12", c.len()),
            ));
        }
        let num = |i: usize, what: &str| {
            c[i].parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    FormatError::new(
                        file,
                        format!("line {row}: {what} {:?} is not a number", c[i]),
                    )
                })
        };
        let dof = match c[1] {
            "5" => Dof::Five,
            "6" => Dof::Six,
            other => {
                return Err(FormatError::new(
                    file,
                    format!("line {row}: dof {other:?} is not 5 or 6"),
                ))
            }
        };
        let time = num(2, "time_s")?;
        let sample = match c[3] {
            "valid" => {
                let rotation = rotation_from_quaternion(
                    num(7, "qw")?,
                    num(8, "qx")?,
                    num(9, "qy")?,
                    num(10, "qz")?,
                )
                .ok_or_else(|| {
                    FormatError::new(
                        file,
                        format!("line {row}: the quaternion is not a rotation (its length is far from 1)"),
                    )
                })?;
                Sample {
                    time,
                    position: Vector3::new(num(4, "x_mm")?, num(5, "y_mm")?, num(6, "z_mm")?),
                    rotation,
                    status: SampleStatus::Valid,
                    error: if c[11].is_empty() {
                        None
                    } else {
                        Some(num(11, "error_mm")?)
                    },
                }
            }
            "missing" => Sample::missing(time),
            other => {
                return Err(FormatError::new(
                    file,
                    format!("line {row}: status {other:?} is not valid or missing"),
                ))
            }
        };
        match tools.iter_mut().find(|t| t.name == c[0]) {
            Some(tool) => {
                if tool.dof != dof {
                    return Err(FormatError::new(
                        file,
                        format!("line {row}: tool {} changes its dof", c[0]),
                    ));
                }
                tool.samples.push(sample);
            }
            None => tools.push(Tool {
                name: c[0].to_owned(),
                dof,
                samples: vec![sample],
            }),
        }
    }
    let mut log = TrackingLog {
        format: "carina-csv",
        tools,
        warnings: Vec::new(),
    };
    log.put_in_time_order();
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let log = TrackingLog {
            format: "carina-csv",
            tools: vec![Tool {
                name: "tip".into(),
                dof: Dof::Five,
                samples: vec![
                    Sample {
                        time: 0.5,
                        position: Vector3::new(12.5, -40.25, -210.0),
                        rotation: nalgebra::UnitQuaternion::from_euler_angles(0.3, 0.2, 0.1),
                        status: SampleStatus::Valid,
                        error: Some(0.31),
                    },
                    Sample::missing(0.525),
                ],
            }],
            warnings: vec![],
        };
        let text = write_plain_csv(&log);
        let back = read_plain_csv("t.csv", &text).unwrap();
        assert_eq!(back.tools[0].dof, Dof::Five);
        assert_eq!(back.tools[0].samples[1].status, SampleStatus::Missing);
        let (a, b) = (&log.tools[0].samples[0], &back.tools[0].samples[0]);
        assert!((a.position - b.position).norm() < 1e-12);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
        assert_eq!(b.error, Some(0.31));
        assert!(read_plain_csv("t.csv", "tool,x\n").is_err());
    }
}
