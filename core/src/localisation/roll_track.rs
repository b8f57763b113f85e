//! The camera's roll followed on its own, as the paper does: only the image tells it (a 5-DoF coil cannot), and
//! its errors are of another kind than the position's: a view that looks alike at two rolls gives a reading half
//! a turn off, and down a straight bronchus none at all. A Kalman filter of the angle and its rate, on an
//! unwrapped angle whose innovations are wrapped into (−180°, 180°], so that a roll crossing ±180° moves on without
//! a jump; a reading too far from the prediction for its spread is refused, and a run of refusals (the track
//! itself gone wrong) restarts it at the reading.

use nalgebra::{Matrix2, Vector2};

use crate::registration::wrap_degrees;

/// How the roll moves and how far its readings are trusted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RollTracking {
    /// The rate's random walk, degrees per second per √s: how quickly a hand turns the scope.
    pub rate_noise_deg: f64,
    /// A reading's standard deviation, degrees, where the image tells the roll clearly: the registration's
    /// refined pose, its roll sweep's best standing at least `clear_contrast` above the sweep's median.
    pub reading_sd_deg: f64,
    /// Below this contrast a reading's spread grows as one over the contrast: a fainter peak is a flatter
    /// likelihood (on the demo phantom's whole recordings, readings at contrast 0.02–0.03 scatter some 8–10°
    /// robust SD, at 0.04–0.06 some 3–5°, above 0.3 some 1.5–2°). Only readings as clear as this, or from the
    /// roll search alone as clear, count towards a restart: a track carried by the video's turns is not given up
    /// for faint readings.
    pub clear_contrast: f64,
    /// A reading from the roll search alone (mode d: the EM tip's position and view held), where the 6-DoF
    /// refinement did not register, is this many times as wide: the tip's millimetre of error is taken up by a
    /// wrong roll (its readings scatter some 2.4 times as widely as the refined pose's on the same fields).
    pub unrefined_widening: f64,
    /// The 6-DoF refinement's curvature ([`crate::registration::PoseEstimate::curvature`]) says how closely the
    /// image pins the roll down once the lens's place across the view, which a roll about the coil swings round,
    /// is let go within the EM tip's own spread: its cost's Hessian worth this many nats a unit, the tip's
    /// spreads the prior on the shift and the tilt. Down a round bronchus a roll and a shift across the view
    /// make the same picture, and the roll is pinned only as well as the tip's millimetre pins the place: the
    /// readings there agree with each other on a roll some tens of degrees wrong (their errors come from the same
    /// wall and the same EM error, so they do not average out). Over the demo phantom's whole recording of seed
    /// 3, readings pinned within 8° (at 50 nats) are good to 1.2° RMS, those pinned to 16–32° are 34° RMS off,
    /// three in four further than 15°, two in five at a contrast above 0.1.
    pub curvature_nats: f64,
    /// A refined reading pinned within this many degrees is taken at its contrast's spread; one pinned less
    /// closely, at that spread times the ratio to the power `pinned_power`: as a spread, the curvature's is some
    /// five times too wide where it is small and too narrow where it is large.
    pub pinned_sd_deg: f64,
    pub pinned_power: f64,
    /// A reading further than this many standard deviations of its innovation is refused.
    pub gate_sd: f64,
    /// After this many readings refused in a row, the track restarts at the next; once it has taken
    /// `confirmed_after` readings since it started, after `restart_after_confirmed`. A track the readings have
    /// borne out for a while, carried between them by the video's turns, is not given up for a stretch of
    /// readings that agree with each other but not with it: a view alike at two rolls, or a bronchus whose
    /// shape the mesh does not match, gives such stretches, some tens of fields long.
    pub restart_after: usize,
    pub confirmed_after: usize,
    pub restart_after_confirmed: usize,
    /// The standard deviation of a turn read from the video between two fields whose textures agree perfectly,
    /// degrees ([`crate::registration::image_turn`]); a turn read at correlation c is taken at this over c².
    pub turn_sd_deg: f64,
    /// The spread a restarted track starts with, degrees, and its rate's, degrees per second.
    pub start_sd_deg: f64,
    pub start_rate_sd_deg: f64,
}

impl Default for RollTracking {
    fn default() -> Self {
        Self {
            rate_noise_deg: 40.0,
            reading_sd_deg: 3.0,
            clear_contrast: 0.05,
            unrefined_widening: 2.5,
            curvature_nats: 50.0,
            pinned_sd_deg: 6.0,
            pinned_power: 3.0,
            gate_sd: 4.0,
            restart_after: 8,
            confirmed_after: 25,
            restart_after_confirmed: 25,
            turn_sd_deg: 0.15,
            start_sd_deg: 10.0,
            start_rate_sd_deg: 20.0,
        }
    }
}

/// Where a reading of the roll comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ReadingSource {
    /// The 6-DoF refinement's pose, its roll pinned by the refinement's curvature to within `pinned_sd_deg`
    /// ([`RollTracking::curvature_nats`]) where that is known.
    Refined { pinned_sd_deg: Option<f64> },
    /// The roll search alone (mode d).
    RollSearch,
}

/// What a reading did to the track.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RollReading {
    /// Taken into the track.
    Used,
    /// Too far from the prediction: left out.
    Refused,
    /// The track (re)started at it.
    Started,
}

/// The roll's track: an unwrapped angle and its rate, degrees and degrees per second, with their covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct RollTrack {
    options: RollTracking,
    state: Option<(Vector2<f64>, Matrix2<f64>)>,
    refused_in_a_row: usize,
    /// Readings taken since the track (re)started.
    taken: usize,
}

impl RollTrack {
    pub fn new(options: RollTracking) -> Self {
        Self {
            options,
            state: None,
            refused_in_a_row: 0,
            taken: 0,
        }
    }

    /// Moves the track on by `dt` seconds: the angle by its rate, the spread by the rate's random walk.
    pub fn predict(&mut self, dt: f64) {
        let q = self.options.rate_noise_deg.powi(2);
        if let Some((x, p)) = &mut self.state {
            let f = Matrix2::new(1.0, dt, 0.0, 1.0);
            *x = f * *x;
            // The white-noise-acceleration model's process covariance.
            let noise = Matrix2::new(dt.powi(3) / 3.0, dt.powi(2) / 2.0, dt.powi(2) / 2.0, dt) * q;
            *p = f * *p * f.transpose() + noise;
        }
    }

    /// Moves the track on by a turn of `degrees` the video showed over the `dt` seconds since the last field, its
    /// two fields' textures agreeing at `correlation`: the angle by the turn, its spread by the turn's, and the
    /// rate to the turn's (what the hand did, not what a steady rate would have).
    pub fn predict_turned(&mut self, dt: f64, degrees: f64, correlation: f64) {
        let sd = self.options.turn_sd_deg / correlation.clamp(0.05, 1.0).powi(2);
        if let Some((x, p)) = &mut self.state {
            x[0] += degrees;
            let rate_sd = if dt > 0.0 { 2.0 * sd / dt } else { 0.0 };
            if dt > 0.0 {
                x[1] = degrees / dt;
            }
            *p = Matrix2::new(p[(0, 0)] + sd * sd, 0.0, 0.0, rate_sd * rate_sd);
        }
    }

    /// A reading's standard deviation, degrees: its sweep's `contrast`, and whether it comes from the refined
    /// pose and, if so, how closely the refinement's curvature pinned its roll (degrees, where it says).
    pub fn reading_sd(&self, contrast: f64, source: ReadingSource) -> f64 {
        let o = &self.options;
        let faint = (o.clear_contrast / contrast.max(1e-3)).max(1.0);
        let widening = match source {
            ReadingSource::Refined { pinned_sd_deg } => pinned_sd_deg.map_or(1.0, |pinned| {
                (pinned / o.pinned_sd_deg).powf(o.pinned_power).max(1.0)
            }),
            ReadingSource::RollSearch => o.unrefined_widening,
        };
        o.reading_sd_deg * faint * widening
    }

    /// Takes a reading of the roll, degrees, with its standard deviation.
    pub fn read(&mut self, degrees: f64, sd_deg: f64) -> RollReading {
        let r = sd_deg * sd_deg;
        let Some((x, p)) = &mut self.state else {
            self.start(degrees, sd_deg);
            return RollReading::Started;
        };
        let innovation = wrap_degrees(degrees - x[0]);
        let s = p[(0, 0)] + r;
        if innovation.abs() > self.options.gate_sd * s.sqrt() {
            let o = &self.options;
            if sd_deg > o.reading_sd_deg * o.unrefined_widening {
                return RollReading::Refused;
            }
            self.refused_in_a_row += 1;
            let patience = if self.taken >= o.confirmed_after {
                o.restart_after_confirmed
            } else {
                o.restart_after
            };
            if self.refused_in_a_row > patience {
                self.start(degrees, sd_deg);
                return RollReading::Started;
            }
            return RollReading::Refused;
        }
        self.refused_in_a_row = 0;
        self.taken += 1;
        let gain = Vector2::new(p[(0, 0)], p[(1, 0)]) / s;
        *x += gain * innovation;
        *p = (Matrix2::identity() - gain * Vector2::new(1.0, 0.0).transpose()) * *p;
        // Symmetric against rounding.
        *p = (*p + p.transpose()) / 2.0;
        RollReading::Used
    }

    /// Sets the roll to a reading that is known to be right (a reviewer's): never refused, it replaces the angle
    /// and keeps the rate, and counts as confirmed.
    pub fn anchor(&mut self, degrees: f64, sd_deg: f64) {
        let rate = self.state.as_ref().map(|(x, p)| (x[1], p[(1, 1)]));
        let (rate, rate_variance) = rate.unwrap_or((0.0, self.options.start_rate_sd_deg.powi(2)));
        self.state = Some((
            Vector2::new(wrap_degrees(degrees), rate),
            Matrix2::new(sd_deg * sd_deg, 0.0, 0.0, rate_variance),
        ));
        self.refused_in_a_row = 0;
        self.taken = self.taken.max(self.options.confirmed_after);
    }

    /// Starts at a reading: at least as uncertain as the reading itself.
    fn start(&mut self, degrees: f64, sd_deg: f64) {
        let o = &self.options;
        self.state = Some((
            Vector2::new(wrap_degrees(degrees), 0.0),
            Matrix2::new(
                o.start_sd_deg.max(sd_deg).powi(2),
                0.0,
                0.0,
                o.start_rate_sd_deg.powi(2),
            ),
        ));
        self.refused_in_a_row = 0;
        self.taken = 0;
    }

    /// The roll, degrees in (−180°, 180°], and its standard deviation; `None` before any reading.
    pub fn estimate(&self) -> Option<(f64, f64)> {
        self.state
            .as_ref()
            .map(|(x, p)| (wrap_degrees(x[0]), p[(0, 0)].sqrt()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    const REFINED: ReadingSource = ReadingSource::Refined {
        pinned_sd_deg: None,
    };

    /// A track held at 0° by the video's turns, then read `fields` times at a roll drifting steadily to `to`
    /// degrees, each reading clear and pinned to within `pinned` degrees: where the track ends.
    fn after_a_drift(pinned: f64, to: f64, fields: usize) -> f64 {
        let mut track = RollTrack::new(RollTracking::default());
        for _ in 0..40 {
            track.predict_turned(0.02, 0.0, 0.9);
            track.read(0.0, track.reading_sd(0.3, REFINED));
        }
        let source = ReadingSource::Refined {
            pinned_sd_deg: Some(pinned),
        };
        for k in 1..=fields {
            track.predict_turned(0.02, 0.0, 0.9);
            track.read(to * k as f64 / fields as f64, track.reading_sd(0.3, source));
        }
        track.estimate().unwrap().0
    }

    #[test]
    fn readings_the_curvature_does_not_pin_do_not_draw_the_track_off() {
        // Seed 3's narrow bronchus: clear readings drifting 50° off over some ninety fields, which the
        // refinement's curvature pins to no better than 20-25°.
        let unpinned = after_a_drift(24.0, -50.0, 90);
        assert!(unpinned.abs() < 5.0, "{unpinned:.1}°");
        // The same drift pinned as closely as a told roll is, the track follows.
        let pinned = after_a_drift(4.0, -50.0, 90);
        assert!((pinned + 50.0).abs() < 10.0, "{pinned:.1}°");
        let options = RollTracking::default();
        let track = RollTrack::new(options);
        let at = |pinned: f64| {
            track.reading_sd(
                0.3,
                ReadingSource::Refined {
                    pinned_sd_deg: Some(pinned),
                },
            )
        };
        assert_eq!(at(options.pinned_sd_deg / 2.0), options.reading_sd_deg);
        assert!((at(2.0 * options.pinned_sd_deg) - 8.0 * options.reading_sd_deg).abs() < 1e-9);
    }

    #[test]
    fn a_turning_roll_is_followed_across_the_wrap_and_its_false_readings_refused() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let noise = Normal::new(0.0, 3.0).unwrap();
        let mut track = RollTrack::new(RollTracking::default());
        let dt = 0.02;
        let (mut sum, mut n, mut raw) = (0.0, 0usize, 0.0);
        let mut refused = 0;
        for k in 0..1500 {
            let t = k as f64 * dt;
            // 150° → past 180° → −150°: a steady turn of 20°/s with a slow wobble.
            let truth = wrap_degrees(150.0 + 20.0 * t + 10.0 * (0.5 * t).sin());
            track.predict(dt);
            if k % 3 == 2 {
                // Every third field the view has no roll to tell.
                continue;
            }
            let mut reading = truth + noise.sample(&mut rng);
            let flipped = k % 50 == 7;
            if flipped {
                // A view alike at two rolls, half a turn apart.
                reading += 180.0;
            }
            let outcome = track.read(wrap_degrees(reading), 3.0);
            if flipped && k > 10 {
                assert_eq!(outcome, RollReading::Refused, "field {k}");
                refused += 1;
            }
            let (estimate, sd) = track.estimate().unwrap();
            let error = wrap_degrees(estimate - truth);
            assert!(error.abs() < 180.0);
            if k > 50 {
                sum += error * error;
                raw += wrap_degrees(reading - truth).powi(2) * f64::from(!flipped);
                n += 1;
                assert!(sd < 3.0, "field {k}: sd {sd}");
            }
        }
        let rms = (sum / n as f64).sqrt();
        let raw = (raw / n as f64).sqrt();
        assert!(refused >= 18, "{refused}");
        // Smoothed below the readings' own 3°, and never jumping at ±180°.
        assert!(rms < 0.6 * raw, "{rms:.2}° against {raw:.2}°");
    }

    #[test]
    fn the_videos_turn_carries_the_roll_where_the_image_tells_none() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (reading, turn_noise) = (
            Normal::new(0.0, 3.0).unwrap(),
            Normal::new(0.0, 0.1).unwrap(),
        );
        let dt = 0.02;
        let truth = |t: f64| 40.0 * (0.7 * t).sin() + 25.0 * (1.9 * t).sin();
        let (mut with_turns, mut without) = (
            RollTrack::new(RollTracking::default()),
            RollTrack::new(RollTracking::default()),
        );
        let (mut worst_with, mut worst_without) = (0f64, 0f64);
        for k in 0..1500 {
            let t = k as f64 * dt;
            if k > 0 {
                let turn = truth(t) - truth(t - dt) + turn_noise.sample(&mut rng);
                with_turns.predict_turned(dt, turn, 0.8);
                without.predict(dt);
            }
            // Readings only in the first and the last second: 28 s between down a bronchus that tells none.
            if !(50..1450).contains(&k) {
                let z = wrap_degrees(truth(t) + reading.sample(&mut rng));
                with_turns.read(z, 3.0);
                without.read(z, 3.0);
            } else {
                let error =
                    |track: &RollTrack| wrap_degrees(track.estimate().unwrap().0 - truth(t)).abs();
                worst_with = worst_with.max(error(&with_turns));
                worst_without = worst_without.max(error(&without));
            }
        }
        // The turns' noise adds up as a random walk (0.1° a field over 1 400 fields: some 4°); without them the
        // track keeps its last rate while the hand turns back and forth.
        assert!(worst_with < 12.0, "{worst_with:.1}°");
        assert!(worst_without > 30.0, "{worst_without:.1}°");
        let (_, sd) = with_turns.estimate().unwrap();
        assert!(sd < 3.0, "{sd}");
    }

    #[test]
    fn a_confirmed_track_outlasts_a_stretch_of_agreeing_false_readings() {
        let options = RollTracking::default();
        let mut track = RollTrack::new(options);
        let dt = 0.02;
        for _ in 0..40 {
            track.predict_turned(dt, 0.5, 0.8);
            let (roll, _) = track.estimate().unwrap_or((0.0, 0.0));
            track.read(roll, 3.0);
        }
        let (before, _) = track.estimate().unwrap();
        // A bronchus whose shape reads 60° off for 20 fields, every reading agreeing with the last.
        for _ in 0..20 {
            track.predict_turned(dt, 0.5, 0.8);
            let (roll, _) = track.estimate().unwrap();
            assert_eq!(
                track.read(wrap_degrees(roll + 60.0), 3.0),
                RollReading::Refused
            );
        }
        let (after, _) = track.estimate().unwrap();
        assert!(
            (wrap_degrees(after - before) - 10.0).abs() < 0.5,
            "{before} → {after}"
        );
        // Longer than a confirmed track's patience, and it follows them.
        let outcomes: Vec<RollReading> = (0..options.restart_after_confirmed)
            .map(|_| {
                track.predict_turned(dt, 0.5, 0.8);
                track.read(wrap_degrees(after + 60.0), 3.0)
            })
            .collect();
        assert!(outcomes.contains(&RollReading::Started), "{outcomes:?}");
    }

    #[test]
    fn faint_readings_barely_move_a_track_and_never_restart_it() {
        let options = RollTracking::default();
        let mut track = RollTrack::new(options);
        for _ in 0..40 {
            track.predict_turned(0.02, 0.0, 0.9);
            track.read(0.0, track.reading_sd(0.3, REFINED));
        }
        let clear = track.reading_sd(0.3, REFINED);
        let faint = track.reading_sd(0.01, REFINED);
        assert!((clear - options.reading_sd_deg).abs() < 1e-12);
        assert!(faint > 3.0 * clear, "{faint} against {clear}");
        assert!(track.reading_sd(0.3, ReadingSource::RollSearch) > 2.0 * clear);
        // A stretch of faint readings agreeing on a roll 12° off pulls the track a little way, and a stretch of
        // faint readings 90° off, however long, neither moves nor restarts it.
        for _ in 0..30 {
            track.predict_turned(0.02, 0.0, 0.9);
            track.read(12.0, faint);
        }
        let (pulled, _) = track.estimate().unwrap();
        assert!(pulled > 0.0 && pulled < 6.0, "{pulled}");
        for _ in 0..100 {
            track.predict_turned(0.02, 0.0, 0.9);
            assert_eq!(track.read(pulled + 90.0, faint), RollReading::Refused);
        }
        let (kept, _) = track.estimate().unwrap();
        assert!((kept - pulled).abs() < 1e-9, "{pulled} → {kept}");
    }

    #[test]
    fn a_track_gone_wrong_restarts_at_the_readings_and_a_silent_one_widens() {
        let mut track = RollTrack::new(RollTracking::default());
        for _ in 0..20 {
            track.predict(0.02);
            track.read(10.0, 3.0);
        }
        // The scope is turned by 90° between two fields (a reset of the tracker's frame, say): every reading now
        // disagrees, and after a run of them the track follows.
        let mut outcomes = Vec::new();
        for _ in 0..12 {
            track.predict(0.02);
            outcomes.push(track.read(100.0, 3.0));
        }
        assert_eq!(outcomes[0], RollReading::Refused);
        assert!(outcomes.contains(&RollReading::Started));
        let (roll, _) = track.estimate().unwrap();
        assert!((roll - 100.0).abs() < 3.0, "{roll}");
        let (_, before) = track.estimate().unwrap();
        for _ in 0..25 {
            track.predict(0.02);
        }
        let (_, after) = track.estimate().unwrap();
        assert!(after > 2.0 * before, "{before} → {after}");
    }
}
