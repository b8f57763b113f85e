use axum::Json;
use utoipa::OpenApi;

use super::{
    assets, audit, bodies, dataset_versions, em_samples, extract, frame_labels, frames, jobs,
    label_export, login, members, problem, projects, rater_agreement, re_track, registered_poses,
    rerun_viewer, resumable_uploads, review_queue, sessions, slices, subjects, tags, tokens, users,
};

/// How a caller proves who they are: an API token, or the session cookie of a log-in (whose changes also carry
/// `X-CSRF-Token`). Which role each route needs is in the docs' security page.
struct Credentials;

impl utoipa::Modify for Credentials {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        use utoipa::openapi::security::{
            ApiKey, ApiKeyValue, HttpAuthScheme, HttpBuilder, SecurityRequirement, SecurityScheme,
        };
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "token",
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some("an API token, carina_…"))
                    .build(),
            ),
        );
        components.add_security_scheme(
            "session",
            SecurityScheme::ApiKey(ApiKey::Cookie(ApiKeyValue::new("carina_session"))),
        );
        openapi.security = Some(vec![
            SecurityRequirement::new("token", Vec::<String>::new()),
            SecurityRequirement::new("session", Vec::<String>::new()),
        ]);
    }
}

#[derive(OpenApi)]
#[openapi(
    modifiers(&Credentials),
    info(
        title = "carina",
        description = "Review and annotation server for respiratory-motion-aware bronchoscope tracking. \
                       Errors are RFC 9457 problem documents (application/problem+json) with a stable `code`."
    ),
    paths(
        projects::create, projects::list, projects::get, projects::update, projects::delete,
        subjects::create, subjects::list, subjects::get, subjects::update, subjects::delete,
        sessions::create, sessions::list, sessions::get, sessions::update, sessions::delete,
        assets::upload, assets::list, assets::get, assets::update, assets::delete, assets::content, slices::slice_png, em_samples::samples, frames::frame,
        jobs::kinds, jobs::submit, jobs::list, jobs::get, jobs::cancel, jobs::log, jobs::job_events,
        jobs::all_job_events, registered_poses::poses, registered_poses::render, audit::project, audit::asset, audit::everything, login::login, login::logout, login::me,
        members::list, members::set, members::remove, users::list, users::create, users::update,
        tokens::list, tokens::create, tokens::revoke,
        frame_labels::list, frame_labels::put, frame_labels::history, rater_agreement::agreement_of,
        label_export::csv, label_export::plus_sequence, re_track::re_track, rerun_viewer::recording,
        review_queue::queue,
        dataset_versions::create, dataset_versions::list, dataset_versions::get, dataset_versions::bundle,
        dataset_versions::import,
        resumable_uploads::discover, resumable_uploads::create, resumable_uploads::offset, resumable_uploads::get,
        resumable_uploads::append, resumable_uploads::terminate,
        tags::tag_project, tags::untag_project, tags::tag_subject, tags::untag_subject, tags::tag_session,
        tags::untag_session, tags::tag_asset, tags::untag_asset, tags::search,
    ),
    components(schemas(
        problem::Problem, bodies::Project, bodies::Subject, bodies::Session, bodies::Asset, bodies::Job,
        bodies::JobLogEntry, bodies::Time, projects::CreateProject, projects::UpdateProject, subjects::CreateSubject,
        subjects::UpdateSubject, sessions::CreateSession, sessions::UpdateSession, assets::UpdateAsset,
        jobs::SubmitJob, jobs::JobKindInfo, registered_poses::PosesPage, registered_poses::PoseView, registered_poses::SpreadView, em_samples::SamplesView, em_samples::ToolView, em_samples::SampleView, extract::Listing<bodies::Project>, bodies::AuditEntry, extract::Listing<bodies::AuditEntry>, login::LogIn, login::Me,
        bodies::User, bodies::Member, bodies::Token, bodies::IssuedToken, members::SetRole, users::CreateUser,
        users::UpdateUser, tokens::CreateToken, crate::domain::ProjectRole,
        bodies::FrameLabel, frame_labels::LabelField, rater_agreement::AgreementView, rater_agreement::RaterView,
        rater_agreement::PairView, rater_agreement::FleissView, rater_agreement::RollLimits,
        review_queue::ReviewQueue, review_queue::QueuedField,
        bodies::DatasetVersion, bodies::ImportedBundle, dataset_versions::CreateVersion,
        extract::Listing<bodies::DatasetVersion>, bodies::ResumableUpload, tags::SearchHit,
    )),
    tags(
        (name = "lab", description = "Projects, subjects and sessions: how a lab curates its data."),
        (name = "assets", description = "Files of a session: CT volumes, videos, EM logs, calibrations, results."),
        (name = "jobs", description = "Work done by the workers: submit, follow, cancel, read the log."),
        (name = "review", description = "Reviewers' labels of a tracked video's fields, and how far they agree."),
        (name = "data sets", description = "Immutable versions of a project's data, their bundles, and bundles imported from elsewhere."),
        (name = "people", description = "Logging in and out, who the caller is, their API tokens, people and their roles in projects."),
    )
)]
pub struct ApiDoc;

/// The OpenAPI 3.1 document of this API, generated from the handlers.
pub async fn document() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}
