//! The render endpoint's rate limit per person: a token bucket each, filled at the configured rate up to twice
//! it, so that a reviewer dragging the view is served smoothly while a script cannot take the server's cores.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use crate::domain::UserId;

pub struct RenderRate {
    per_second: f64,
    burst: f64,
    buckets: Mutex<HashMap<UserId, (f64, Instant)>>,
}

/// How many people's buckets are kept before the full ones are dropped (a full bucket is a new one).
const KEPT: usize = 10_000;

impl RenderRate {
    /// `per_second` 0 means no limit.
    pub fn new(per_second: f64) -> Self {
        Self {
            per_second,
            burst: (2.0 * per_second).max(1.0),
            buckets: Mutex::new(HashMap::new()),
        }
    }

    /// Takes one render for `who` at `now`; `Err(wait)` says how long until the next is allowed.
    pub fn take(&self, who: UserId, now: Instant) -> Result<(), Duration> {
        if self.per_second <= 0.0 {
            return Ok(());
        }
        let mut buckets = self.buckets.lock().expect("not poisoned");
        if buckets.len() > KEPT {
            let (rate, burst) = (self.per_second, self.burst);
            buckets.retain(|_, (tokens, at)| {
                *tokens + now.duration_since(*at).as_secs_f64() * rate < burst
            });
        }
        let (tokens, at) = buckets.entry(who).or_insert((self.burst, now));
        *tokens =
            (*tokens + now.duration_since(*at).as_secs_f64() * self.per_second).min(self.burst);
        *at = now;
        if *tokens >= 1.0 {
            *tokens -= 1.0;
            Ok(())
        } else {
            Err(Duration::from_secs_f64((1.0 - *tokens) / self.per_second))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_burst_of_twice_the_rate_then_the_rate() {
        let limit = RenderRate::new(10.0);
        let who = UserId::generate();
        let t0 = Instant::now();
        for _ in 0..20 {
            assert!(limit.take(who, t0).is_ok());
        }
        let wait = limit.take(who, t0).unwrap_err();
        assert!((wait.as_secs_f64() - 0.1).abs() < 1e-6, "{wait:?}");
        assert!(limit.take(who, t0 + Duration::from_millis(100)).is_ok());
        assert!(limit.take(who, t0 + Duration::from_millis(100)).is_err());
        // Someone else has a bucket of their own.
        assert!(limit.take(UserId::generate(), t0).is_ok());
        assert!(RenderRate::new(0.0).take(who, t0).is_ok(), "0: no limit");
    }
}
