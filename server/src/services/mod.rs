//! Work that several handlers, jobs and commands share, each in one place: what a file is
//! ([`file_summary`]), how a file becomes an asset ([`ingest`]), and how a stored asset is decoded
//! ([`decoded_assets`]).

pub mod decoded_assets;
pub mod file_summary;
pub mod ingest;
