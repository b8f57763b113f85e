//! People and their credentials: users, log-in sessions and API tokens. Secrets reach the store only as
//! digests; checking a password and deciding on back-off is the accounts service's (`services::accounts`).

use async_trait::async_trait;

use super::StoreResult;
use crate::domain::{ProjectId, TokenId, UserId, UserName};

#[derive(Debug, Clone, PartialEq)]
pub struct User {
    pub id: UserId,
    pub name: UserName,
    pub is_admin: bool,
    pub created_at: i64,
    pub created_by: UserName,
}

/// A user as the log-in check needs them: with the password's hash and the back-off state.
#[derive(Debug, Clone)]
pub struct Credentials {
    pub user: User,
    pub password_hash: String,
    pub failed_logins: i64,
    pub locked_until: Option<i64>,
}

pub struct NewUser {
    pub name: UserName,
    pub password_hash: String,
    pub is_admin: bool,
    pub created_by: UserName,
}

/// A log-in session: the user, and the token the pages send back with every change.
#[derive(Debug, Clone)]
pub struct LoginSession {
    pub user: User,
    pub csrf_token: String,
    pub expires_at: i64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ApiToken {
    pub id: TokenId,
    pub user_id: UserId,
    pub name: String,
    /// Read-only tokens may only read.
    pub can_write: bool,
    /// The projects the token is limited to; `None` for every project its user may reach.
    pub projects: Option<Vec<ProjectId>>,
    pub created_at: i64,
    pub expires_at: i64,
    pub revoked_at: Option<i64>,
}

/// What an administrator may change about a user; `None` leaves it as it is.
#[derive(Default)]
pub struct UserPatch {
    pub is_admin: Option<bool>,
    /// A new password's hash; setting one ends the user's log-in sessions.
    pub password_hash: Option<String>,
}

pub struct NewApiToken {
    pub user_id: UserId,
    pub name: String,
    pub token_sha256: String,
    pub can_write: bool,
    pub projects: Option<Vec<ProjectId>>,
    pub expires_at: i64,
}

#[async_trait]
pub trait AccountStore: Send + Sync {
    /// A name already taken is a conflict. Recorded in the audit log as `new.created_by`'s change.
    async fn create_user(&self, new: NewUser) -> StoreResult<User>;
    async fn credentials(&self, name: &UserName) -> StoreResult<Option<Credentials>>;
    async fn list_users(&self) -> StoreResult<Vec<User>>;
    async fn get_user(&self, id: UserId) -> StoreResult<User>;
    /// Recorded in the audit log as `by`'s change.
    async fn update_user(&self, id: UserId, patch: UserPatch, by: &UserName) -> StoreResult<User>;
    /// Counts one more consecutive failure, refusing attempts until `locked_until`.
    async fn record_failed_login(&self, id: UserId, locked_until: Option<i64>) -> StoreResult<()>;
    async fn record_login(&self, id: UserId) -> StoreResult<()>;

    async fn start_login_session(
        &self,
        user: UserId,
        token_sha256: &str,
        csrf_token: &str,
        expires_at: i64,
    ) -> StoreResult<()>;
    /// The session of this token digest if it has not expired at `now`.
    async fn login_session(
        &self,
        token_sha256: &str,
        now: i64,
    ) -> StoreResult<Option<LoginSession>>;
    async fn end_login_session(&self, token_sha256: &str) -> StoreResult<()>;
    /// A one-time log-in link's secret (as its digest), good until `expires_at`.
    async fn create_login_ticket(
        &self,
        user: UserId,
        token_sha256: &str,
        expires_at: i64,
    ) -> StoreResult<()>;
    /// The ticket's user if it is unused and unexpired at `now`; the ticket is gone afterwards either way.
    async fn redeem_login_ticket(&self, token_sha256: &str, now: i64) -> StoreResult<Option<User>>;

    async fn create_api_token(&self, new: NewApiToken) -> StoreResult<ApiToken>;
    /// The token of this digest with its user, if it is neither revoked nor expired at `now`.
    async fn api_token(
        &self,
        token_sha256: &str,
        now: i64,
    ) -> StoreResult<Option<(User, ApiToken)>>;
    async fn list_api_tokens(&self, user: UserId) -> StoreResult<Vec<ApiToken>>;
    async fn revoke_api_token(&self, user: UserId, id: TokenId) -> StoreResult<()>;
}
