//! Work that several handlers, jobs and commands share, each in one place: what a file is
//! ([`file_summary`]), how a file becomes an asset ([`ingest`]), and how a stored asset is decoded
//! ([`decoded_assets`]), and the virtual view at a registered pose ([`virtual_views`]).

pub mod accounts;
pub mod dataset_bundles;
pub mod dataset_versions;
pub mod decoded_assets;
pub mod dicom_deidentification;
pub mod file_summary;
pub mod ingest;
pub mod label_export;
pub mod rater_agreement;
pub mod render_rate;
pub mod resumable_uploads;
pub mod video_frames;
pub mod virtual_views;
