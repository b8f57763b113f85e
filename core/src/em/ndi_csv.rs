//! NDI tracker CSV logs, in the two shapes real files come in:
//! - **NDI Track exports**: one row per frame, a block of columns per tool starting at `Port …`
//!   (`Port 1` or `Port 0x01: <name> s/n:<serial>`), with `Frame`, `State`, `Q0,Qx,Qy,Qz` (or `Rx,Ry,Rz` in
//!   degrees), `Tx,Ty,Tz` (mm) and `Error`; an optional `Time [sec]` column; a missing value written as
//!   `-3.697314E28` or a state of `Missing`.
//! - **Combined-API sample logs**: a preamble, then `Sample:,Hour,Minutes,Seconds,ms,Xa,Ya,Za,qoa,qxa,qya,qza,Xb,…`
//!   with a block of seven columns per sensor (suffix a, b, c, …), a sensor that was not seen written as zeros,
//!   a trailing comma, and often a truncated last line.
//!
//! Euler angles are taken as NDI documents them: rotation = Rz(Rz) · Ry(Ry) · Rx(Rx).

use nalgebra::{UnitQuaternion, Vector3};

use super::tracking_log::rotation_from_quaternion;
use super::{Dof, Sample, SampleStatus, Tool, TrackingLog};
use crate::FormatError;

/// NDI's marker for "no value".
const MISSING: f64 = -3.0e28;

fn cells(line: &str) -> Vec<String> {
    let mut cells: Vec<String> = line.split(',').map(|c| c.trim().to_owned()).collect();
    while cells.last().is_some_and(|c| c.is_empty()) {
        cells.pop();
    }
    cells
}

fn number(cell: Option<&String>) -> Option<f64> {
    cell.and_then(|c| c.parse::<f64>().ok())
        .filter(|v| v.is_finite() && *v > MISSING)
}

pub fn read_ndi_csv(file: &str, text: &str) -> Result<TrackingLog, FormatError> {
    let lines: Vec<&str> = text.lines().collect();
    let header_at = lines.iter().position(|l| {
        let c = cells(l);
        c.first()
            .is_some_and(|f| f.eq_ignore_ascii_case("Sample:") || f.eq_ignore_ascii_case("Sample"))
            || c.iter().any(|x| x.starts_with("Port"))
    });
    let Some(header_at) = header_at else {
        return Err(FormatError::new(
            file,
            "is not a tracking log carina reads: no NDI header row (`Sample:,Hour,…` or `…,Port 1,…`), and not a PLUS sequence or carina CSV",
        ));
    };
    let header = cells(lines[header_at]);
    let mut log = if header.iter().any(|c| c.starts_with("Port")) {
        read_track_export(file, &header, &lines[header_at + 1..])
    } else {
        read_combined_api(file, &header, &lines[header_at + 1..])
    }?;
    log.put_in_time_order();
    Ok(log)
}

fn read_combined_api(
    file: &str,
    header: &[String],
    rows: &[&str],
) -> Result<TrackingLog, FormatError> {
    let column = |name: &str| header.iter().position(|h| h.eq_ignore_ascii_case(name));
    let (Some(hour), Some(minute), Some(second), Some(ms)) = (
        column("Hour"),
        column("Minutes"),
        column("Seconds"),
        column("ms"),
    ) else {
        return Err(FormatError::new(
            file,
            "the Sample: header lacks Hour, Minutes, Seconds or ms",
        ));
    };
    // Sensor blocks: X<s>, Y<s>, Z<s>, qo<s>, qx<s>, qy<s>, qz<s> for each suffix s.
    let mut blocks = Vec::new();
    for (n, name) in header.iter().enumerate() {
        if let Some(suffix) = name.strip_prefix('X').filter(|s| !s.is_empty()) {
            let find = |p: &str| column(&format!("{p}{suffix}"));
            let parts = [
                Some(n),
                find("Y"),
                find("Z"),
                find("qo"),
                find("qx"),
                find("qy"),
                find("qz"),
            ];
            if parts.iter().all(Option::is_some) {
                blocks.push((suffix.to_owned(), parts.map(|p| p.unwrap_or_default())));
            }
        }
    }
    if blocks.is_empty() {
        return Err(FormatError::new(
            file,
            "the Sample: header names no sensor columns (Xa, Ya, Za, qoa, …)",
        ));
    }
    let mut tools: Vec<Tool> = blocks
        .iter()
        .map(|(s, _)| Tool {
            name: format!("sensor {s}"),
            dof: Dof::Six,
            samples: Vec::new(),
        })
        .collect();
    let mut warnings = Vec::new();
    let mut skipped = 0;
    let needed = blocks
        .iter()
        .flat_map(|(_, p)| p.iter())
        .max()
        .copied()
        .unwrap_or(0)
        .max(ms);
    for (n, row) in rows.iter().enumerate() {
        let c = cells(row);
        if c.iter().all(|x| x.is_empty()) {
            continue;
        }
        if c.len() <= needed {
            skipped += 1;
            if n + 1 < rows.len() {
                warnings.push(format!(
                    "row {} has {} of {} columns and was skipped",
                    n + 1,
                    c.len(),
                    needed + 1
                ));
            }
            continue;
        }
        let time = match (
            number(c.get(hour)),
            number(c.get(minute)),
            number(c.get(second)),
            number(c.get(ms)),
        ) {
            (Some(h), Some(m), Some(s), Some(ms)) => h * 3600.0 + m * 60.0 + s + ms / 1000.0,
            _ => {
                return Err(FormatError::new(
                    file,
                    format!("row {}: the time columns are not numbers", n + 1),
                ))
            }
        };
        for (tool, (_, p)) in tools.iter_mut().zip(&blocks) {
            let v: Vec<f64> = p.iter().map(|&i| number(c.get(i)).unwrap_or(0.0)).collect();
            // The logger writes a sensor it did not see as all zeros; a zero quaternion is no rotation at all.
            let (Some(rotation), true) = (
                rotation_from_quaternion(v[3], v[4], v[5], v[6]),
                v[..3].iter().all(|p| p.is_finite()),
            ) else {
                tool.samples.push(Sample::missing(time));
                continue;
            };
            tool.samples.push(Sample {
                time,
                position: Vector3::new(v[0], v[1], v[2]),
                rotation,
                status: SampleStatus::Valid,
                error: None,
            });
        }
    }
    if skipped == 1 && rows.last().is_some_and(|l| !l.trim().is_empty()) {
        warnings.push("the last row is truncated and was skipped".into());
    }
    Ok(TrackingLog {
        format: "ndi-combined-api-csv",
        tools,
        warnings,
    })
}

fn read_track_export(
    file: &str,
    header: &[String],
    rows: &[&str],
) -> Result<TrackingLog, FormatError> {
    let starts: Vec<usize> = (0..header.len())
        .filter(|&n| header[n].starts_with("Port"))
        .collect();
    let time_column = header
        .iter()
        .position(|h| h.to_ascii_lowercase().starts_with("time"));
    let mut warnings = Vec::new();
    struct Block {
        start: usize,
        end: usize,
    }
    let blocks: Vec<Block> = starts
        .iter()
        .enumerate()
        .map(|(n, &s)| Block {
            start: s,
            end: starts.get(n + 1).copied().unwrap_or(header.len()),
        })
        .collect();
    let find =
        |b: &Block, name: &str| (b.start..b.end).find(|&i| header[i].eq_ignore_ascii_case(name));
    let mut tools = Vec::new();
    let mut layouts = Vec::new();
    for b in &blocks {
        let title = header[b.start].trim();
        // "Port 0x01: Aurora 5DOF s/n:1234" names the tool; "Port 1" is all an older export gives.
        let name = title
            .split_once(':')
            .map_or(title, |(_, n)| n.trim())
            .to_owned();
        let upper = name.to_ascii_uppercase();
        let dof = if upper.contains("5DOF") || upper.contains("5-DOF") || upper.contains("5 DOF") {
            Dof::Five
        } else {
            Dof::Six
        };
        let position = [find(b, "Tx"), find(b, "Ty"), find(b, "Tz")];
        let quaternion = [find(b, "Q0"), find(b, "Qx"), find(b, "Qy"), find(b, "Qz")];
        let euler = [find(b, "Rx"), find(b, "Ry"), find(b, "Rz")];
        if position.iter().any(Option::is_none) {
            return Err(FormatError::new(
                file,
                format!("the columns of {title} lack Tx, Ty or Tz"),
            ));
        }
        let rotation_kind = if quaternion.iter().all(Option::is_some) {
            true
        } else if euler.iter().all(Option::is_some) {
            false
        } else {
            return Err(FormatError::new(
                file,
                format!("the columns of {title} have neither Q0..Qz nor Rx..Rz"),
            ));
        };
        layouts.push((
            position,
            quaternion,
            euler,
            rotation_kind,
            find(b, "State"),
            find(b, "Error"),
            find(b, "Frame"),
        ));
        tools.push(Tool {
            name: if name.is_empty() {
                title.to_owned()
            } else {
                name
            },
            dof,
            samples: Vec::new(),
        });
    }
    if time_column.is_none() {
        warnings.push(
            "no Time column: sample times are the tracker frame number at 40 Hz (Aurora's rate)"
                .into(),
        );
    }
    for (n, row) in rows.iter().enumerate() {
        let c = cells(row);
        if c.iter().all(|x| x.is_empty()) {
            continue;
        }
        for (tool, (position, quaternion, euler, is_quaternion, state, error, frame)) in
            tools.iter_mut().zip(&layouts)
        {
            let time = match (time_column, frame) {
                (Some(t), _) => number(c.get(t)),
                (None, Some(f)) => number(c.get(*f)).map(|f| f / 40.0),
                (None, None) => None,
            };
            let Some(time) = time else {
                warnings.push(format!("row {} has no usable time and was skipped", n + 1));
                break;
            };
            let state_text = state
                .and_then(|s| c.get(s))
                .map(String::as_str)
                .unwrap_or("OK");
            let p: Vec<Option<f64>> = position
                .iter()
                .map(|i| i.and_then(|i| number(c.get(i))))
                .collect();
            let rotation = if *is_quaternion {
                let q: Vec<Option<f64>> = quaternion
                    .iter()
                    .map(|i| i.and_then(|i| number(c.get(i))))
                    .collect();
                match (q[0], q[1], q[2], q[3]) {
                    (Some(w), Some(x), Some(y), Some(z)) => rotation_from_quaternion(w, x, y, z),
                    _ => None,
                }
            } else {
                let r: Vec<Option<f64>> = euler
                    .iter()
                    .map(|i| i.and_then(|i| number(c.get(i))))
                    .collect();
                match (r[0], r[1], r[2]) {
                    (Some(rx), Some(ry), Some(rz)) => Some(
                        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rz.to_radians())
                            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), ry.to_radians())
                            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), rx.to_radians()),
                    ),
                    _ => None,
                }
            };
            let missing = state_text.eq_ignore_ascii_case("Missing")
                || state_text.eq_ignore_ascii_case("Disabled")
                || c.iter()
                    .skip(position[0].unwrap_or(0))
                    .take(1)
                    .any(|x| x.eq_ignore_ascii_case("Missing"));
            match (missing, p[0], p[1], p[2], rotation) {
                (false, Some(x), Some(y), Some(z), Some(rotation)) => tool.samples.push(Sample {
                    time,
                    position: Vector3::new(x, y, z),
                    rotation,
                    status: SampleStatus::Valid,
                    error: error.and_then(|e| number(c.get(e))),
                }),
                _ => tool.samples.push(Sample::missing(time)),
            }
        }
    }
    Ok(TrackingLog {
        format: "ndi-track-csv",
        tools,
        warnings,
    })
}

/// Writes an NDI Track CSV export (quaternion form): one row per sample time shared by the tools (the tools of
/// a log written here are sampled together, as a tracker samples all ports at once), a block of columns per
/// tool, `Missing` with NDI's −3.697314E28 where a tool was not seen. A tool whose name says `5DOF` reads back
/// as 5-DoF.
pub fn write_ndi_track_csv(log: &TrackingLog) -> String {
    use std::fmt::Write as _;
    let mut out = String::from("Tools,Time [sec]");
    for (n, tool) in log.tools.iter().enumerate() {
        let _ = write!(
            out,
            ",Port 0x{:02X}: {},Frame,Face,State,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error",
            n + 1,
            tool.name.replace(',', " ")
        );
    }
    out.push('\n');
    let rows = log.tools.iter().map(|t| t.samples.len()).max().unwrap_or(0);
    for r in 0..rows {
        let time = log
            .tools
            .iter()
            .find_map(|t| t.samples.get(r))
            .map_or(0.0, |s| s.time);
        let _ = write!(out, "{},{time:.6}", log.tools.len());
        for tool in &log.tools {
            match tool.samples.get(r) {
                Some(s) if s.is_valid() => {
                    let q = s.rotation.quaternion();
                    let _ = write!(
                        out,
                        ",,{r},1,OK,{:.6},{:.6},{:.6},{:.6},{:.4},{:.4},{:.4},{:.4}",
                        q.w,
                        q.i,
                        q.j,
                        q.k,
                        s.position.x,
                        s.position.y,
                        s.position.z,
                        s.error.unwrap_or(0.0)
                    );
                }
                _ => {
                    out.push_str(&format!(",,{r},1,Missing"));
                    for _ in 0..8 {
                        out.push_str(",-3.697314E28");
                    }
                }
            }
        }
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn track_export_with_names_time_missing_values_and_euler() {
        let text = "Tools,Time [sec],Port 0x01: Aurora 5DOF s/n:3AC4,Frame,Face,State,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error,\
            Port 0x02: Reference,Frame,Face,State,Rx,Ry,Rz,Tx,Ty,Tz,Error\n\
            2,10.000,,1201,1,OK,1,0,0,0,1.5,2.5,-300.0,0.12,,1201,1,OK,0,0,90,10,20,30,0.2\n\
            2,10.025,,1202,1,Missing,-3.697314E28,-3.697314E28,-3.697314E28,-3.697314E28,-3.697314E28,-3.697314E28,-3.697314E28,-3.697314E28,,1202,1,OK,0,0,90,10,20,31,0.2\n";
        let log = read_ndi_csv("track.csv", text).unwrap();
        assert_eq!(log.format, "ndi-track-csv");
        let tip = &log.tools[0];
        assert_eq!(tip.name, "Aurora 5DOF s/n:3AC4");
        assert_eq!(tip.dof, Dof::Five);
        assert_eq!(tip.samples.len(), 2);
        assert_eq!(tip.samples[0].error, Some(0.12));
        assert_eq!(tip.samples[1].status, SampleStatus::Missing);
        let reference = &log.tools[1];
        assert_eq!(reference.dof, Dof::Six);
        assert!((reference.samples[1].time - 10.025).abs() < 1e-12);
        let x_axis = reference.samples[0].rotation * Vector3::x();
        assert!(
            (x_axis - Vector3::y()).norm() < 1e-9,
            "Rz = 90° turns x into y: {x_axis}"
        );
    }

    #[test]
    fn no_header_is_a_clear_error() {
        let err = read_ndi_csv("notes.csv", "a,b,c\n1,2,3\n").unwrap_err();
        assert!(err.problem.contains("no NDI header row"), "{err}");
    }
}
