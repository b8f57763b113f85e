//! carina: the server of the respiratory-motion-aware bronchoscope tracking system. CLI, configuration,
//! HTTP API, store, job queue and workers; the science lives in `carina-core`.

pub mod api;
pub mod app;
pub mod cli;
pub mod config;
pub mod domain;
pub mod jobs;
pub mod rerun_output;
pub mod services;
pub mod store;
pub mod telemetry;
