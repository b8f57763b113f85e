//! Work that several handlers, jobs and commands share, each in one place: what a file is
//! ([`file_summary`]).

pub mod file_summary;
