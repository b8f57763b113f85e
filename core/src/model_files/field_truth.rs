//! `ground_truth/frames.csv` of a generated phantom: every video field's true camera pose (in the CT and in the EM
//! field generator's frame), breathing phase, branch, roll and damage, one row per field, top field first.

use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::error::FormatError;
use crate::phantom::bronchoscope_render::Damage;
use crate::registration::FieldParity;

/// The truth of one field.
#[derive(Debug, Clone, PartialEq)]
pub struct FieldTruth {
    pub frame: usize,
    pub time_s: f64,
    pub field: FieldParity,
    /// Breathing phase, 0 to 1 (0: end of exhalation).
    pub phase: f64,
    /// The breathing mode's coefficient at that instant.
    pub b1: f64,
    /// The airway branch the camera is in.
    pub branch: usize,
    /// The camera's pose in CT LPS mm (OpenCV camera frame: x right, y down, z along the view).
    pub camera_to_ct: Isometry3<f64>,
    /// The same pose in the EM field generator's frame.
    pub camera_to_fg: Isometry3<f64>,
    /// The roll the bronchoscope was turned by about its view axis, degrees.
    pub roll_deg: f64,
    pub damage: Option<Damage>,
}

/// The file's header line.
pub const FIELD_TRUTH_HEADER: &str = "frame,time_s,field,phase,b1,branch,ct_x,ct_y,ct_z,ct_qw,ct_qx,ct_qy,ct_qz,fg_x,fg_y,fg_z,fg_qw,fg_qx,fg_qy,fg_qz,roll_deg,damage";

impl FieldTruth {
    /// The field's row of the file (no line end), at the precision the phantom writes.
    pub fn to_csv_row(&self) -> String {
        let (c, f) = (&self.camera_to_ct, &self.camera_to_fg);
        let (cq, fq) = (c.rotation, f.rotation);
        let damage = self
            .damage
            .and_then(|d| serde_json::to_value(d).ok())
            .and_then(|v| v.as_str().map(str::to_owned))
            .unwrap_or_default();
        format!(
            "{},{:.4},{},{:.5},{:.5},{},{:.4},{:.4},{:.4},{:.7},{:.7},{:.7},{:.7},{:.4},{:.4},{:.4},{:.7},{:.7},{:.7},{:.7},{:.3},{damage}",
            self.frame,
            self.time_s,
            self.field.name(),
            self.phase,
            self.b1,
            self.branch,
            c.translation.x, c.translation.y, c.translation.z, cq.w, cq.i, cq.j, cq.k,
            f.translation.x, f.translation.y, f.translation.z, fq.w, fq.i, fq.j, fq.k,
            self.roll_deg,
        )
    }
}

/// Reads the phantom's per-field ground truth.
pub fn read_field_truth(path: &Path) -> Result<Vec<FieldTruth>, FormatError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| FormatError::new(&file, format!("cannot be read: {e}")))?;
    parse_field_truth(&file, &text)
}

/// [`read_field_truth`] from the file's text; `file` names it in errors.
pub fn parse_field_truth(file: &str, text: &str) -> Result<Vec<FieldTruth>, FormatError> {
    let mut lines = text.lines();
    if lines.next().map(str::trim) != Some(FIELD_TRUTH_HEADER) {
        return Err(FormatError::new(
            file,
            format!("is not a phantom's frames.csv: its header is not `{FIELD_TRUTH_HEADER}`"),
        ));
    }
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(n, line)| {
            let at = |problem: String| FormatError::new(file, format!("line {}: {problem}", n + 2));
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            if cells.len() != 22 {
                return Err(at(format!("has {} columns, not 22", cells.len())));
            }
            let number = |c: usize| -> Result<f64, FormatError> {
                cells[c]
                    .parse::<f64>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| at(format!("column {} is not a number: `{}`", c + 1, cells[c])))
            };
            let index = |c: usize| -> Result<usize, FormatError> {
                cells[c]
                    .parse::<usize>()
                    .map_err(|_| at(format!("column {} is not a count: `{}`", c + 1, cells[c])))
            };
            let pose = |c: usize| -> Result<Isometry3<f64>, FormatError> {
                let q = Quaternion::new(
                    number(c + 3)?,
                    number(c + 4)?,
                    number(c + 5)?,
                    number(c + 6)?,
                );
                if (q.norm() - 1.0).abs() > 1e-3 {
                    return Err(at(format!(
                        "the quaternion in columns {}–{} is not a unit one",
                        c + 4,
                        c + 7
                    )));
                }
                Ok(Isometry3::from_parts(
                    Translation3::new(number(c)?, number(c + 1)?, number(c + 2)?),
                    UnitQuaternion::from_quaternion(q),
                ))
            };
            let field = match cells[2] {
                "top" => FieldParity::Top,
                "bottom" => FieldParity::Bottom,
                other => return Err(at(format!("the field is `{other}`, not top or bottom"))),
            };
            let damage = match cells[21] {
                "" => None,
                other => Some(
                    serde_json::from_value(serde_json::Value::String(other.into())).map_err(
                        |_| at(format!("the damage `{other}` is not one the phantom makes")),
                    )?,
                ),
            };
            Ok(FieldTruth {
                frame: index(0)?,
                time_s: number(1)?,
                field,
                phase: number(3)?,
                b1: number(4)?,
                branch: index(5)?,
                camera_to_ct: pose(6)?,
                camera_to_fg: pose(13)?,
                roll_deg: number(20)?,
                damage,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_read_back_and_bad_ones_are_named() {
        let text = format!(
            "{FIELD_TRUTH_HEADER}\n0,0.0000,top,0.10000,0.20000,3,1.0000,2.0000,3.0000,1.0000000,0.0000000,0.0000000,0.0000000,4.0000,5.0000,6.0000,0.0000000,1.0000000,0.0000000,0.0000000,12.500,\n\
             0,0.0200,bottom,0.10100,0.20100,3,1.1000,2.0000,3.0000,1.0000000,0.0000000,0.0000000,0.0000000,4.0000,5.0000,6.0000,0.0000000,1.0000000,0.0000000,0.0000000,12.600,blur\n"
        );
        let rows = parse_field_truth("frames.csv", &text).unwrap();
        assert_eq!(rows.len(), 2);
        // Written back, the rows are the text they were read from.
        let written: Vec<String> = rows.iter().map(FieldTruth::to_csv_row).collect();
        assert_eq!(
            format!("{FIELD_TRUTH_HEADER}\n{}\n", written.join("\n")),
            text
        );
        assert_eq!(rows[1].field, FieldParity::Bottom);
        assert_eq!(rows[1].damage, Some(Damage::Blur));
        assert_eq!(rows[0].camera_to_ct.translation.vector.x, 1.0);
        assert!((rows[0].camera_to_fg.rotation.angle() - std::f64::consts::PI).abs() < 1e-9);
        let bad = text.replace("bottom,0.10100", "middle,0.10100");
        let e = parse_field_truth("frames.csv", &bad).unwrap_err();
        assert!(
            e.to_string().contains("line 3") && e.to_string().contains("middle"),
            "{e}"
        );
        assert!(parse_field_truth("frames.csv", "frame,time\n").is_err());
    }
}
