//! The HTTP API, end to end, against a real server on 127.0.0.1:0 — on SQLite and on PostgreSQL — one module
//! per resource, the helpers in `tests/common`.

#[path = "../common/mod.rs"]
mod common;
#[path = "../../server/static_digest.rs"]
mod static_digest;

mod assets;
mod audit;
mod datasets;
mod deidentification;
mod hostile_clients;
mod jobs;
mod lab;
mod operations;
mod people;
mod permissions;
mod quotas;
mod registration;
mod resumable_uploads;
mod review;
mod tags;
mod views;
