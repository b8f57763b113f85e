use nalgebra::{UnitQuaternion, Vector3};

/// The rotation a logged quaternion stands for. Trackers write unit quaternions to four or more decimals; one
/// far from unit length (all zeros for "not seen", or garbage) is no rotation at all.
pub(crate) fn rotation_from_quaternion(
    w: f64,
    x: f64,
    y: f64,
    z: f64,
) -> Option<UnitQuaternion<f64>> {
    let q = nalgebra::Quaternion::new(w, x, y, z);
    let norm = q.norm();
    (norm.is_finite() && (0.5..=2.0).contains(&norm)).then(|| UnitQuaternion::from_quaternion(q))
}

/// Degrees of freedom a sensor measures. A 5-DoF coil gives position and its axis; its roll about that axis
/// is arbitrary and nothing downstream may trust it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Dof {
    Five,
    Six,
}

impl Dof {
    pub fn count(self) -> u8 {
        match self {
            Self::Five => 5,
            Self::Six => 6,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SampleStatus {
    Valid,
    /// Not seen, out of volume, flagged invalid by the tracker, or a placeholder value.
    Missing,
}

/// One measurement of a tool: its pose in the tracker's (field generator's) frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Seconds on the log's own clock.
    pub time: f64,
    /// Tool origin in tracker coordinates, millimetres.
    pub position: Vector3<f64>,
    /// Tool-to-tracker rotation.
    pub rotation: UnitQuaternion<f64>,
    pub status: SampleStatus,
    /// The tracker's own error estimate (RMS, mm), where it gives one.
    pub error: Option<f64>,
}

impl Sample {
    pub fn missing(time: f64) -> Self {
        Self {
            time,
            position: Vector3::zeros(),
            rotation: UnitQuaternion::identity(),
            status: SampleStatus::Missing,
            error: None,
        }
    }

    pub fn is_valid(&self) -> bool {
        self.status == SampleStatus::Valid
    }

    /// The tool's z axis in tracker coordinates: what a 5-DoF coil really measures.
    pub fn axis(&self) -> Vector3<f64> {
        self.rotation * Vector3::z()
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Tool {
    pub name: String,
    pub dof: Dof,
    /// In time order.
    pub samples: Vec<Sample>,
}

impl Tool {
    pub fn valid_count(&self) -> usize {
        self.samples.iter().filter(|s| s.is_valid()).count()
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct TrackingLog {
    /// e.g. `plus-sequence`, `ndi-track-csv`, `ndi-combined-api-csv`, `carina-csv`.
    pub format: &'static str,
    pub tools: Vec<Tool>,
    pub warnings: Vec<String>,
}

impl TrackingLog {
    pub fn tool(&self, name: &str) -> Option<&Tool> {
        self.tools.iter().find(|t| t.name == name)
    }

    /// The tool called `name`, or else the one whose name differs only in punctuation and spaces (a PLUS
    /// sequence keeps only the letters and digits of an NDI tool's name).
    pub fn find_tool(&self, name: &str) -> Option<&Tool> {
        let key = |s: &str| -> String { s.chars().filter(|c| c.is_alphanumeric()).collect() };
        self.tool(name)
            .or_else(|| self.tools.iter().find(|t| key(&t.name) == key(name)))
    }

    /// The log's one tool of `dof` degrees of freedom, if it has exactly one.
    pub fn only_tool(&self, dof: Dof) -> Option<&Tool> {
        let mut of_kind = self.tools.iter().filter(|t| t.dof == dof);
        match (of_kind.next(), of_kind.next()) {
            (Some(t), None) => Some(t),
            _ => None,
        }
    }

    /// The tools' names, quoted, for messages.
    pub fn tool_names(&self) -> String {
        if self.tools.is_empty() {
            return "none".into();
        }
        self.tools
            .iter()
            .map(|t| format!("{:?}", t.name))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Sorts each tool's samples by time (stably), saying so when a file had them out of order (a restarted
    /// recording, rows pasted twice): everything downstream relies on the order.
    pub fn put_in_time_order(&mut self) {
        let mut reordered = Vec::new();
        for tool in &mut self.tools {
            if !tool.samples.windows(2).all(|w| w[0].time <= w[1].time) {
                tool.samples.sort_by(|a, b| a.time.total_cmp(&b.time));
                reordered.push(tool.name.clone());
            }
        }
        if !reordered.is_empty() {
            self.warnings.push(format!(
                "samples are not in time order for {}; they were sorted by time",
                reordered.join(", ")
            ));
        }
    }

    /// First and last sample time over all tools.
    pub fn time_range(&self) -> Option<(f64, f64)> {
        let times = self
            .tools
            .iter()
            .flat_map(|t| t.samples.iter().map(|s| s.time));
        times.fold(None, |range, t| match range {
            None => Some((t, t)),
            Some((lo, hi)) => Some((f64::min(lo, t), f64::max(hi, t))),
        })
    }
}
