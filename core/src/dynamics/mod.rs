//! The camera's dynamics (the paper's Eq. 3): second-order auto-regression learned by maximum likelihood from
//! training sequences, the chart that makes a view direction a state that can be auto-regressed, and the camera's
//! dynamics trained from its trajectories.

mod autoregression;
mod camera_dynamics;
mod direction_chart;

pub use autoregression::{Ar2Model, Ar2Moments, DynamicsError, Likelihood, Oscillator};
pub use camera_dynamics::{camera_state, train_camera_dynamics, Trajectory, CAMERA_STATE};
pub use direction_chart::DirectionChart;

#[cfg(test)]
pub(crate) use autoregression::tests::breathing_and_nodding;
