//! The camera's dynamics (the paper's Eq. 3): second-order auto-regression learned by maximum likelihood from
//! training sequences, and the chart that makes a view direction a state that can be auto-regressed.

mod autoregression;
mod direction_chart;

pub use autoregression::{Ar2Model, Ar2Moments, DynamicsError, Likelihood, Oscillator};
pub use direction_chart::DirectionChart;
