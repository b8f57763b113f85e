//! carina: the server of the respiratory-motion-aware bronchoscope tracking system. CLI, configuration,
//! HTTP API, store, job queue and workers; the science lives in `carina-core`.

pub mod airway;
pub mod api;
pub mod app;
pub mod bench;
pub mod cli;
pub mod config;
pub mod demo;
pub mod domain;
pub mod inspect;
pub mod jobs;
pub mod store;
pub mod telemetry;
