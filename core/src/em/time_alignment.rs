//! Tracking samples at video frame times: position interpolated linearly, rotation by SLERP, between the two
//! valid samples that bracket each frame. A frame with no valid sample on both sides within `max_gap` gets
//! `None`: it is marked, never filled silently.

use super::{Sample, SampleStatus, Tool};

/// How the tracker's clock relates to the video's, and how far apart bracketing samples may be.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alignment {
    /// Tracker time minus video time, seconds: a frame at video time t is looked up at t + offset.
    pub clock_offset: f64,
    /// Largest time between the two samples used for one frame, seconds.
    pub max_gap: f64,
}

/// The clock offset when nothing says otherwise: the tracker's recording and the video taken to start together
/// (the first sample of any tool at the first frame).
pub fn starting_together(log: &super::TrackingLog, frame_times: &[f64]) -> f64 {
    log.time_range().map_or(0.0, |r| r.0) - frame_times.first().copied().unwrap_or(0.0)
}

/// One entry per frame time, in order; `None` where no valid sample is near enough.
pub fn resample(tool: &Tool, frame_times: &[f64], alignment: Alignment) -> Vec<Option<Sample>> {
    let valid: Vec<&Sample> = tool.samples.iter().filter(|s| s.is_valid()).collect();
    frame_times
        .iter()
        .map(|&frame_time| {
            let t = frame_time + alignment.clock_offset;
            // First valid sample at or after t.
            let after = valid.partition_point(|s| s.time < t);
            let b = valid.get(after)?;
            if b.time == t {
                return Some(Sample {
                    time: frame_time,
                    ..(*b).clone()
                });
            }
            let a = valid.get(after.checked_sub(1)?)?;
            if b.time - a.time > alignment.max_gap {
                return None;
            }
            let w = (t - a.time) / (b.time - a.time);
            Some(Sample {
                time: frame_time,
                position: a.position.lerp(&b.position, w),
                rotation: a
                    .rotation
                    .try_slerp(&b.rotation, w, 1e-12)
                    .unwrap_or(if w < 0.5 { a.rotation } else { b.rotation }),
                status: SampleStatus::Valid,
                error: match (a.error, b.error) {
                    (Some(x), Some(y)) => Some(x.max(y)),
                    _ => None,
                },
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::em::Dof;
    use nalgebra::{UnitQuaternion, Vector3};

    fn moving_tool() -> Tool {
        // 40 Hz, moving 2 mm/s along x and turning 30°/s about z; the sample at 0.1 s is missing.
        let samples = (0..20)
            .map(|n| {
                let t = n as f64 / 40.0;
                if n == 4 {
                    return Sample::missing(t);
                }
                Sample {
                    time: t,
                    position: Vector3::new(2.0 * t, 5.0, -100.0),
                    rotation: UnitQuaternion::from_axis_angle(
                        &Vector3::z_axis(),
                        (30.0 * t).to_radians(),
                    ),
                    status: SampleStatus::Valid,
                    error: Some(0.2),
                }
            })
            .collect();
        Tool {
            name: "tip".into(),
            dof: Dof::Five,
            samples,
        }
    }

    #[test]
    fn interpolation_is_exact_for_steady_motion() {
        let tool = moving_tool();
        let aligned = resample(
            &tool,
            &[0.0125, 0.2, 0.3125],
            Alignment {
                clock_offset: 0.0,
                max_gap: 0.06,
            },
        );
        for (s, t) in aligned.iter().zip([0.0125, 0.2, 0.3125]) {
            let s = s.as_ref().unwrap();
            assert!((s.position.x - 2.0 * t).abs() < 1e-12);
            assert!((s.rotation.angle() - (30.0 * t).to_radians()).abs() < 1e-12);
        }
    }

    #[test]
    fn frames_without_nearby_samples_are_marked() {
        let tool = moving_tool();
        let strict = Alignment {
            clock_offset: 0.0,
            max_gap: 0.03,
        };
        // 0.1 s is missing, so 0.09 s lies between 0.075 and 0.125: a 0.05 s gap, over the limit.
        let aligned = resample(&tool, &[-0.01, 0.09, 0.6], strict);
        assert_eq!(aligned, vec![None, None, None]);
        let lenient = Alignment {
            clock_offset: 0.0,
            max_gap: 0.06,
        };
        assert!(resample(&tool, &[0.09], lenient)[0].is_some());
    }

    #[test]
    fn the_clock_offset_shifts_the_lookup() {
        let tool = moving_tool();
        let shifted = resample(
            &tool,
            &[0.0],
            Alignment {
                clock_offset: 0.25,
                max_gap: 0.06,
            },
        );
        let s = shifted[0].as_ref().unwrap();
        assert_eq!(
            s.time, 0.0,
            "the sample is reported at the frame's own time"
        );
        assert!((s.position.x - 0.5).abs() < 1e-12);
    }
}
